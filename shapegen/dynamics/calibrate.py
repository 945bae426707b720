"""Calibrate the crane model to identified frequencies (weighted least squares), and write it back.

The model of each log i is the linearised double pendulum at the log's hoisting length plus one
effective offset, f₁,₂(ℓ_i + Δℓ, R_i; payload): Δℓ stands for everything that makes the real
pendulum longer or shorter than the drum reading (headblock, rope stretch, a spreader of finite
height); R_i, the container's centre of mass below the spreader joint, is free per log (every
lift has its own load distribution); any numeric ``[payload]`` key may be fitted too (one value
for all logs). The residuals are (f_model − f_measured)/σ with σ from each mode's interval.

The parameter covariance is the Gauss–Newton (JᵀWJ)⁻¹; when the fit is worse than the intervals
say (χ²/dof > 1) it is scaled by χ²/dof and the quantile is Student's t with dof degrees of
freedom (the Birge-ratio convention), else the normal one, at the 99 % level of the intervals.

:func:`corrected_config_text` writes the result into the TOML text: every other line, comment and
blank is kept, every changed value keeps its comment and gains ``[calibrated: was ...]``.
Δℓ moves ``[envelope] hoisting_length_m`` and ``nominal_hoisting_length_m`` (the envelope is in
effective lengths from then on); the fitted R widen ``[envelope] offset_m`` when they fall outside.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np
from scipy import stats
from scipy.optimize import least_squares

from shapegen.settings.config import Config, SCHEMA_BY_SECTION, key_lines, parse_config
from shapegen.dynamics.crane import R_ROUNDING_TOLERANCE_M
from shapegen.errors import UserError
from shapegen.dynamics.identify import CI_Z
from shapegen.dynamics.linear import frequencies_hz

LENGTH_OFFSET = "hoisting_length_offset_m"
OFFSET = "offset_m"
DEFAULT_FIT = (OFFSET, LENGTH_OFFSET)
PAYLOAD_KEYS = ("container_mass_kg", "spreader_mass_kg", "container_height_m", "container_width_m",
                "g_m_s2")
#: An identified mode belongs to the model mode whose prediction is within this factor of it.
ASSIGN_FACTOR = 1.3


def fit_keys(names) -> list[str]:
    """Normalise ``--fit`` names (``payload.`` prefix optional); UserError on an unknown one."""
    known = (OFFSET, LENGTH_OFFSET) + PAYLOAD_KEYS
    out = []
    for name in names:
        key = name.split(".", 1)[1] if name.startswith("payload.") else name
        if key not in known:
            raise UserError(f"fit: {name!r} is not a parameter that can be fitted "
                            f"(known: {', '.join(known)})", param="fit")
        if key not in out:
            out.append(key)
    return out


@dataclass(frozen=True)
class LogModes:
    """What calibration needs of one identified log."""

    file: str
    hoisting_length_m: float
    measured_hz: tuple            # (f1 or None, f2 or None)
    sigma_hz: tuple
    signal: str = ""              # the column the modes came from (for messages)

    @property
    def where(self) -> str:
        return f"{self.file}: column {self.signal}" if self.signal else self.file


def _payload(cfg: Config) -> dict:
    return {k: cfg[f"payload.{k}"] for k in PAYLOAD_KEYS}


def model_hz(ell, r, pay: dict):
    """(f₁, f₂) of the linear model (vectorised over ℓ and R)."""
    mu = pay["spreader_mass_kg"] / pay["container_mass_kg"]
    return frequencies_hz(ell, r, mu, pay["container_height_m"], pay["container_width_m"],
                          pay["g_m_s2"])


def assign_modes(cfg: Config, file: str, hoisting_length_m: float | None, modes,
                 signal: str = "") -> LogModes:
    """Match a log's identified modes to the model's f₁ and f₂ (nearest, within a factor 1.3)."""
    if hoisting_length_m is None:
        raise UserError(f"{file}: column hoisting_length_m: missing (add the column, or give --length)")
    pay = _payload(cfg)
    lo, hi = cfg["envelope.offset_m"]
    predicted = [float(x) for x in model_hz(hoisting_length_m, 0.5 * (lo + hi), pay)]
    measured, sigma = [None, None], [None, None]
    for m in modes:
        if m.quality == "poor":
            continue
        k = int(np.argmin([abs(math.log(m.frequency_hz / p)) for p in predicted]))
        if abs(math.log(m.frequency_hz / predicted[k])) > math.log(ASSIGN_FACTOR):
            continue
        s = (m.ci_hz[1] - m.ci_hz[0]) / (2 * CI_Z)
        if measured[k] is None or s < sigma[k]:
            measured[k], sigma[k] = m.frequency_hz, s
    if measured == [None, None]:
        raise UserError(f"{file}: column {signal}: no identified mode near the model's f1 or f2 "
                        f"({predicted[0]:.4f}, {predicted[1]:.4f} Hz at ℓ = {hoisting_length_m:g} m)")
    return LogModes(file, float(hoisting_length_m), tuple(measured), tuple(sigma), signal)


@dataclass
class Calibration:
    keys: list                     # fitted parameter names; offset_m expands to one per log
    names: list                    # one per fitted value ("offset_m[file]" for per-log R)
    values: np.ndarray
    uncertainty: np.ndarray        # half-width of the interval (same level as identify's)
    initial: np.ndarray
    chi2: float
    dof: int
    logs: list                     # per-log dict: R, modes with residuals

    def value(self, key: str) -> float:
        return float(self.values[self.names.index(key)])


def calibrate(cfg: Config, logs: list[LogModes], keys=DEFAULT_FIT) -> Calibration:
    keys = fit_keys(keys)
    per_log_r = OFFSET in keys
    shared = [k for k in keys if k != OFFSET]
    n_eq = sum(m is not None for lg in logs for m in lg.measured_hz)
    n_par = len(shared) + (len(logs) if per_log_r else 0)
    if len(logs) == 1 and len(keys) > 1:
        raise UserError(f"{logs[0].where}: one log for a {len(keys)}-parameter fit "
                        f"({', '.join(keys)}): give logs at two or more hoisting lengths, or fewer --fit keys")
    if n_eq <= n_par:
        raise UserError(f"{logs[-1].where}: {n_eq} identified frequencies for {n_par} parameters "
                        f"({', '.join(keys)}): more logs (other hoisting lengths) are needed")
    pay0 = _payload(cfg)
    r_lo = 0.5 * pay0["container_height_m"] - R_ROUNDING_TOLERANCE_M
    r0 = float(np.clip(cfg["envelope.nominal_offset_m"], *cfg["envelope.offset_m"]))
    names = [f"{OFFSET}[{lg.file}]" for lg in logs] if per_log_r else []
    names += shared
    x0 = ([r0] * len(logs) if per_log_r else []) + [0.0 if k == LENGTH_OFFSET else pay0[k] for k in shared]
    x0 = np.array(x0, float)
    lower = ([r_lo] * len(logs) if per_log_r else []) + [
        -0.9 * min(lg.hoisting_length_m for lg in logs) if k == LENGTH_OFFSET else 1e-6 * pay0[k]
        for k in shared]
    scale = np.array([1.0 if n.startswith(OFFSET) or n == LENGTH_OFFSET else abs(pay0[n]) or 1.0
                      for n in names])
    meas = np.array([m if m is not None else np.nan for lg in logs for m in lg.measured_hz])
    sig = np.array([s if s is not None else np.nan for lg in logs for s in lg.sigma_hz])
    use = np.isfinite(meas)
    ell = np.array([lg.hoisting_length_m for lg in logs])

    def predict(x):
        pay = dict(pay0)
        r = x[:len(logs)] if per_log_r else np.full(len(logs), cfg["envelope.nominal_offset_m"])
        dl = 0.0
        for k, v in zip(shared, x[len(logs) if per_log_r else 0:]):
            if k == LENGTH_OFFSET:
                dl = v
            else:
                pay[k] = v
        f1, f2 = model_hz(ell + dl, r, pay)
        return np.column_stack([f1, f2]).ravel()

    def resid(x):
        return ((predict(x) - meas) / sig)[use]

    sol = least_squares(resid, np.maximum(x0, np.array(lower) + 1e-9), x_scale=scale,
                        bounds=(lower, np.inf), xtol=1e-14, ftol=1e-14, gtol=1e-14)
    chi2 = float(sol.fun @ sol.fun)
    dof = int(use.sum() - x0.size)
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac)
    except np.linalg.LinAlgError:
        raise UserError(f"fit: {', '.join(keys)} cannot be told apart by these logs "
                        f"(the fit is degenerate; fit fewer keys or add hoisting lengths)", param="fit") from None
    birge = chi2 / dof if dof > 0 else 1.0
    q = CI_Z
    if birge > 1.0:
        cov = cov * birge
        q = float(stats.t.ppf(0.5 + 0.5 * (2 * stats.norm.cdf(CI_Z) - 1), dof))
    unc = q * np.sqrt(np.maximum(np.diag(cov), 0.0))
    pred = predict(sol.x).reshape(len(logs), 2)
    out_logs = []
    for i, lg in enumerate(logs):
        rows = []
        for k in (0, 1):
            if lg.measured_hz[k] is None:
                continue
            rows.append({"mode": k + 1, "measured_hz": lg.measured_hz[k], "model_hz": float(pred[i, k]),
                         "residual_hz": float(lg.measured_hz[k] - pred[i, k]),
                         "residual_sigma": float((lg.measured_hz[k] - pred[i, k]) / lg.sigma_hz[k])})
        entry = {"file": lg.file, "hoisting_length_m": lg.hoisting_length_m, "modes": rows}
        if per_log_r:
            entry["offset_m"] = float(sol.x[i])
            entry["offset_uncertainty_m"] = float(unc[i])
        out_logs.append(entry)
    return Calibration(keys, names, sol.x, unc, x0, chi2, dof, out_logs)


# ------------------------------------------------------------------------------ the TOML text

def _fmt(v) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return repr(round(float(v), 6))


def _value_span(lines: list[str], i: int) -> tuple[int, int]:
    """Lines [i, j] holding the value that starts on line i (multi-line arrays)."""
    depth, j = 0, i
    while True:
        bare = re.sub(r'"(?:[^"\\]|\\.)*"', '""', lines[j]).split("#", 1)[0]
        depth += bare.count("[") - bare.count("]") if j > i else \
            bare.split("=", 1)[1].count("[") - bare.split("=", 1)[1].count("]")
        if depth <= 0 or j == len(lines) - 1:
            return i, j
        j += 1


def set_keys(text: str, changes: dict, note: str) -> str:
    """``changes``: {(section, name): (new value, old value)} written into ``text``."""
    lines = text.splitlines()
    where = key_lines(text)
    appended: dict[str, list[str]] = {}
    for (section, name), (new, old) in changes.items():
        mark = f"[calibrated: was {_fmt(old)}{note}]"
        if (section, name) in where:
            i = where[(section, name)] - 1
            i, j = _value_span(lines, i)
            head = lines[i].split("=", 1)[0]
            comment = ""
            m = re.search(r"#(.*)$", re.sub(r'"(?:[^"\\]|\\.)*"', lambda s: "x" * len(s.group(0)), lines[j]))
            if m:
                comment = lines[j][m.start() + 1:].strip()
            lines[i:j + 1] = [f"{head}= {_fmt(new)}  # {comment + ' ' if comment else ''}{mark}"]
            where = key_lines("\n".join(lines))
        else:
            appended.setdefault(section, []).append(f"{name} = {_fmt(new)}  # {mark}")
    for section, new_lines in appended.items():
        if (section,) in where:
            # after the section's last key
            last = max(v for k, v in where.items() if k[:1] == (section,) and len(k) > 1) \
                if any(k[:1] == (section,) and len(k) > 1 for k in where) else where[(section,)]
            i, j = _value_span(lines, last - 1) if last != where[(section,)] else (last - 1, last - 1)
            lines[j + 1:j + 1] = new_lines
        else:
            lines += ["", f"[{section}]"] + new_lines
        where = key_lines("\n".join(lines))
    return "\n".join(lines) + "\n"


def corrected_config_text(cfg: Config, text: str, cal: Calibration) -> tuple[str, dict]:
    """The configuration text with the calibration written in; also {key: (new, old)}."""
    changes: dict = {}
    if LENGTH_OFFSET in cal.names:
        dl = cal.value(LENGTH_OFFSET)
        lo, hi = cfg["envelope.hoisting_length_m"]
        changes[("envelope", "hoisting_length_m")] = ([lo + dl, hi + dl], [lo, hi])
        nom = cfg["envelope.nominal_hoisting_length_m"]
        changes[("envelope", "nominal_hoisting_length_m")] = (nom + dl, nom)
    r_fit = [lg["offset_m"] for lg in cal.logs if "offset_m" in lg]
    if r_fit:
        lo, hi = cfg["envelope.offset_m"]
        new = [min(lo, min(r_fit)), max(hi, max(r_fit))]
        if new != [lo, hi]:
            changes[("envelope", "offset_m")] = (new, [lo, hi])
    for k in cal.keys:
        if k in PAYLOAD_KEYS:
            changes[("payload", k)] = (cal.value(k), cfg[f"payload.{k}"])
    for (section, name) in changes:
        assert name in SCHEMA_BY_SECTION[section]
    new_text = set_keys(text, changes, ", shapegen calibrate")
    parse_config(new_text, cfg.path or "corrected.toml")   # what we write must load
    return new_text, changes
