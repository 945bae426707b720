"""Options shared by several subcommands, parsed and validated at the public edge."""

from __future__ import annotations

import argparse
import math

from shapegen.dynamics.crane import (CraneParameters, DEFAULT_CONTAINER_HEIGHT_M, DEFAULT_CONTAINER_MASS_KG,
                     DEFAULT_CONTAINER_WIDTH_M, DEFAULT_G, DEFAULT_ROPE_SPACING_M,
                     DEFAULT_SPREADER_MASS_KG)
from shapegen.errors import UserError, as_number


def add_standard_options(p: argparse.ArgumentParser) -> None:
    """``--json`` and ``--config`` exist on every subcommand (interfaces.md, issue 7)."""
    p.add_argument("--json", action="store_true", help="machine-readable result on stdout")
    p.add_argument("--config", metavar="FILE", help="crane/rig TOML file (options override it)")


def add_executor_option(p: argparse.ArgumentParser) -> None:
    """``--executor local|dask://HOST:PORT``: where the independent tasks run (executors.py)."""
    p.add_argument("--executor", default=None, metavar="local|dask://HOST:PORT",
                   help="run the tasks on this machine (default) or on a dask.distributed "
                        "scheduler (pip install 'shapegen[cluster]'); same results")


def add_crane_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("crane")
    g.add_argument("--container-mass", type=float, default=DEFAULT_CONTAINER_MASS_KG, metavar="KG")
    g.add_argument("--spreader-mass", type=float, default=DEFAULT_SPREADER_MASS_KG, metavar="KG")
    g.add_argument("--height", type=float, default=DEFAULT_CONTAINER_HEIGHT_M, metavar="M",
                   help="container height a")
    g.add_argument("--width", type=float, default=DEFAULT_CONTAINER_WIDTH_M, metavar="M",
                   help="container width d along the trolley travel")
    g.add_argument("--g", type=float, default=DEFAULT_G, metavar="M/S2")
    g.add_argument("--spreader-rope-spacing", type=float, default=DEFAULT_ROPE_SPACING_M, metavar="M",
                   help="w, rope attachments on the spreader bar (rope models; default 2.438)")
    g.add_argument("--trolley-rope-spacing", type=float, default=DEFAULT_ROPE_SPACING_M, metavar="M",
                   help="d, rope sheaves on the trolley (rope models; default 2.438 = parallel ropes)")


def crane_from_args(args, length_m: float, offset_m: float) -> CraneParameters:
    return CraneParameters(hoisting_length_m=length_m, offset_m=offset_m,
                           container_mass_kg=args.container_mass, spreader_mass_kg=args.spreader_mass,
                           container_height_m=args.height, container_width_m=args.width, g=args.g,
                           spreader_rope_spacing_m=args.spreader_rope_spacing,
                           trolley_rope_spacing_m=args.trolley_rope_spacing)


def float_list(option: str, text: str) -> list[float]:
    """Parse ``"10,15,20"`` into floats; an empty list or a non-number is a UserError."""
    items = [s.strip() for s in str(text).split(",")]
    if not any(items):
        raise UserError(f"{option}: empty list")
    if not all(items):
        raise UserError(f"{option}: empty item in {text!r} (a typo in the grid?)")
    out = []
    for s in items:
        v = as_number(option, s)
        if not math.isfinite(v):
            raise UserError(f"{option}: {s!r} is not a finite number")
        out.append(v)
    return out


def positive_float(option: str, value, allow_zero: bool = False) -> float:
    v = as_number(option, value)
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise UserError(f"{option}: must be a {'non-negative' if allow_zero else 'positive'} "
                        f"finite number, got {value!r}")
    return v


def hoist_profile_option(args, model: str, press_s):
    """``--hoist-profile`` for ``model``: the rope length while the joystick is held
    ``press_s()`` seconds (asked only once the model is known to hoist, so a multibody
    model is the error named first), or None without the option."""
    if not args.hoist_profile:
        return None
    if model == "multibody":
        raise UserError("--hoist-profile: the multibody model has a constant hoisting length; "
                        "use --model masoud or masoud-articulated")
    from shapegen.dynamics.masoud import load_hoist_profile
    return load_hoist_profile(args.hoist_profile, "--hoist-profile", press_s())


def add_force_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--force", action="store_true",
                   help="start a job larger than the work budget (docs/reliability.md)")


def check_budget(args, budget: str, estimate: float, what: str) -> None:
    """Refuse a job whose size ``estimate`` exceeds ``WORK_BUDGETS[budget]`` unless --force."""
    from shapegen.settings.config import WORK_BUDGETS
    cap, unit = WORK_BUDGETS[budget]
    if estimate > cap and not getattr(args, "force", False):
        shown = f"{estimate:,.0f}" if estimate < 1e15 else f"{estimate:.3g}"
        raise UserError(f"{what}: about {shown} {unit}, more than the budget of {cap:,}; "
                        f"shrink the job or pass --force")


def check_output_files(args, options=("csv", "plot")) -> None:
    """Check every output option (``--csv``, ``--plot``, ...) that is set before any work."""
    from shapegen.fileio import check_writable
    for name in options:
        value = getattr(args, name, None)
        if value:
            check_writable(value, f"--{name}")


def add_s7_hoist_options(p: argparse.ArgumentParser) -> None:
    """The S7-200 listing's hoist input for a hoist-length schedule ([hoist_s7200] in --config)."""
    from shapegen.cli.parameters import default, keyed_option
    raw = f"{default('hoist_s7200.raw_min')}:{default('hoist_s7200.raw_max')}"
    mm = f"{default('hoist_s7200.length_at_raw_min_mm')}:{default('hoist_s7200.length_at_raw_max_mm')}"
    g = p.add_argument_group("hoist-length schedule (s7-200): the hoist input and its scaling")
    keyed_option(g, "--hoist-input", "hoist_s7200.input", "analog input word, or a V word a drive link writes",
                 metavar="AIWn|VWn")
    g.add_argument("--hoist-raw", default=raw, metavar="MIN:MAX",
                   help=f"live range in raw counts (default {raw} = 4-20 mA on an EM 231); "
                        f"outside it the reading is stale, 32767/-32768 invalid")
    g.add_argument("--hoist-mm", default=mm, metavar="AT_MIN:AT_MAX",
                   help=f"hoisting length in mm at the live range's ends (default {mm})")
    keyed_option(g, "--hoist-raw-step", "hoist_s7200.raw_step", "the module's resolution in raw counts",
                 suffix=": 12 bits left-justified", metavar="N")


def _int_pair(option: str, text) -> tuple[int, int]:
    parts = str(text).split(":")
    if len(parts) != 2:
        raise UserError(f"{option}: expected MIN:MAX whole numbers, got {text!r}")
    out = []
    for s in parts:
        try:
            out.append(int(s.strip()))
        except ValueError:
            raise UserError(f"{option}: {s.strip()!r} is not a whole number") from None
    return out[0], out[1]


def s7_hoist_from_args(args):
    """The :class:`shapegen.firmware.s7200.HoistAnalog` the options describe, validated."""
    from shapegen.firmware.s7200 import HoistAnalog
    raw_min, raw_max = _int_pair("--hoist-raw", args.hoist_raw)
    mm_min, mm_max = _int_pair("--hoist-mm", args.hoist_mm)
    try:
        step = int(str(args.hoist_raw_step).strip())
    except ValueError:
        raise UserError(f"--hoist-raw-step: {args.hoist_raw_step!r} is not a whole number") from None
    h = HoistAnalog(source=str(args.hoist_input).strip().upper(), raw_min=raw_min, raw_max=raw_max,
                    mm_at_raw_min=mm_min, mm_at_raw_max=mm_max, raw_step=step)
    h.validate()
    return h
