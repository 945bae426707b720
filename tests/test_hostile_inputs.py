"""Hostile inputs (issues 17 and 18): every bad value, file or path ends with exit status 2 and
one stderr line naming the option or file, no traceback, nothing created or changed, promptly.

The cases run in-process (``shapegen.cli.main``) to keep the suite cheap; a SIGALRM guard turns a
hang (a FIFO read, an unbounded loop) into a failure instead of a stuck CI job.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import stat
from pathlib import Path

import pytest

from shapegen.cli import main

import inprocess_cli
from conftest import REFERENCE

LOW = REFERENCE / "um_ei_low_0.1160hz.csv"
HIGH = REFERENCE / "um_ei_high_0.5070hz.csv"
T4 = REFERENCE / "table_4_convolved_command.csv"
TIME_LIMIT_S = 30


class Hang(BaseException):
    """The time limit ran out. Not a TimeoutError: that is an OSError, and the code under test
    turns an OSError from a compiler run into "host compiler not found", exit 2 — a hang would
    read as a one-line refusal."""


def time_limit(seconds: int = TIME_LIMIT_S):
    return inprocess_cli.time_limit(seconds, Hang(f"no answer within {seconds} s (a hang)"))


def snapshot(root: Path) -> dict:
    """Every entry under ``root`` (not following links): kind, and content hash of files."""
    out = {}
    for p in sorted(root.rglob("*")):
        st = os.lstat(p)
        if stat.S_ISREG(st.st_mode):
            out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
        elif stat.S_ISLNK(st.st_mode):
            out[str(p.relative_to(root))] = "-> " + os.readlink(p)
        else:
            out[str(p.relative_to(root))] = stat.S_IFMT(st.st_mode)
    return out


def run(capsys, *argv) -> tuple[int, str, str]:
    capsys.readouterr()                       # nothing of an earlier call counts
    with time_limit():
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as exc:             # argparse's usage errors (exit 2, one line)
            rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


def assert_refused(capsys, root: Path, argv, needle: str) -> str:
    """exit 2, exactly one stderr line naming ``needle``, no traceback, ``root`` unchanged."""
    before = snapshot(root)
    rc, _out, err = run(capsys, *argv)
    assert rc == 2, (argv, rc, err)
    assert err.count("\n") == 1 and err.endswith("\n"), err
    assert "Traceback" not in err and needle in err, (needle, err)
    assert snapshot(root) == before, f"{argv} changed files"
    return err


@pytest.fixture
def work(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "A.csv").write_bytes(LOW.read_bytes())
    (tmp_path / "B.csv").write_bytes(HIGH.read_bytes())
    return tmp_path


# --------------------------------------------------------------------------------------------
# Output policy (issue 17 item 4, "User data destroyed")
# --------------------------------------------------------------------------------------------

DESIGN = ["design", "--shaper", "um-zv", "--freq", "0.5"]

ALIASES = [
    (["convolve", "A.csv", "B.csv", "--out", "A.csv"], "--out"),
    (["convolve", "A.csv", "B.csv", "--out", "./sub/../B.csv"], "--out"),
    (DESIGN + ["--out", "x", "--plot", "x"], "x"),
    (["sweep", "--length", "10,20", "--offset", "1.5", "--csv", "y", "--plot", "y"], "--plot"),
    (["emulate", "A.csv", "--vcd", "z", "--plot", "z"], "--plot"),
    (["simulate", "A.csv", "--length", "20", "--offset", "1.5", "--csv", "A.csv"], "--csv"),
    (["emulate", "--serve", "A.csv", "--eeprom", "A.csv"], "--eeprom"),
    (["render", "sub/A.csv", "--target", "psoc5lp", "--out", "sub"], "SHAPER"),
    (["bench", "--port", "loop://", "trace", "--vcd", "t", "--plot", "t"], "--plot"),
    (["calibrate", "A.csv", "--config", "c.toml", "--out", "c.toml"], "--out"),
]


@pytest.mark.parametrize("argv,needle", ALIASES, ids=[" ".join(a[:1] + a[-2:]) for a, _ in ALIASES])
def test_an_output_is_never_an_input_or_another_output(work, capsys, argv, needle):
    (work / "sub").mkdir()
    (work / "sub" / "A.csv").write_bytes(LOW.read_bytes())
    (work / "c.toml").write_text("[rig]\nkind = \"crane\"\n")
    assert_refused(capsys, work, argv, needle)


def test_an_output_through_a_hard_link_to_an_input_is_refused(work, capsys):
    os.link(work / "A.csv", work / "A_link.csv")
    assert_refused(capsys, work, ["convolve", "A.csv", "B.csv", "--out", "A_link.csv"], "--out")


@pytest.mark.parametrize("kind", ["symlink", "dangling", "fifo", "device", "directory"])
@pytest.mark.parametrize("option", ["--out", "--plot"])
def test_an_output_that_is_not_a_regular_file_is_refused_not_replaced(work, capsys, kind, option):
    target = work / "victim.txt"
    target.write_text("precious")
    path = {"symlink": work / "link", "dangling": work / "dangling", "fifo": work / "fifo",
            "device": Path("/dev/null"), "directory": work / "dir"}[kind]
    if kind == "symlink":
        path.symlink_to(target)
    elif kind == "dangling":
        path.symlink_to(work / "nowhere")
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "directory":
        path.mkdir()
    assert_refused(capsys, work, DESIGN + [option, path], option)
    assert target.read_text() == "precious" and (kind != "device" or stat.S_ISCHR(os.stat(path).st_mode))


@pytest.mark.parametrize("option", ["--out", "--plot", "--csv", "--vcd", "--config", "--params"])
def test_an_empty_file_name_is_an_error(work, capsys, option):
    argv = {"--out": DESIGN, "--plot": DESIGN,
            "--csv": ["sweep", "--length", "10", "--offset", "1.5"],
            "--vcd": ["emulate", "A.csv"], "--config": ["modes", "--length", "20", "--offset", "1.5"],
            "--params": ["emulate", "A.csv"]}[option]
    assert_refused(capsys, work, argv + [option, ""], option)


def test_a_255_byte_file_name_can_be_written(work, capsys):
    name = "s" * 250 + ".json"
    rc, _out, err = run(capsys, *DESIGN, "--out", name)
    assert rc == 0, err
    assert json.loads((work / name).read_text())["format"] == "shapegen.shaper/1"
    assert sorted(p.name for p in work.iterdir()) == sorted(["A.csv", "B.csv", name])


def test_a_replaced_output_keeps_its_permissions(work, capsys):
    (work / "s.json").write_text("{}")
    os.chmod(work / "s.json", 0o640)
    assert run(capsys, *DESIGN, "--out", "s.json")[0] == 0
    assert stat.S_IMODE(os.stat(work / "s.json").st_mode) == 0o640


def _render(capsys, shaper, out):
    rc, _o, err = run(capsys, "render", shaper, "--target", "psoc5lp", "--out", out)
    assert rc == 0, err


@pytest.mark.parametrize("foreign", ["notes.txt", "bench_eeprom.bin", "shaper.csv", "host/mine.o",
                                     "link_to_elsewhere"])
def test_rerender_never_deletes_a_file_it_did_not_write(work, capsys, foreign):
    _render(capsys, "A.csv", "fw")
    p = work / "fw" / foreign
    p.parent.mkdir(exist_ok=True)
    if foreign == "link_to_elsewhere":
        p.symlink_to(work / "B.csv")
    else:
        p.write_bytes(b"user data")
    err = assert_refused(capsys, work, ["render", "B.csv", "--target", "psoc5lp", "--out", "fw"], "--out")
    assert Path(foreign).name in err
    p.unlink()
    _render(capsys, "B.csv", "fw")          # only its own files again: replaced


def test_a_directory_output_that_is_not_a_previous_output_is_refused(work, capsys):
    (work / "mine").mkdir()
    (work / "mine" / "thesis.tex").write_text("precious")
    assert_refused(capsys, work, ["render", "A.csv", "--target", "psoc5lp", "--out", "mine"], "--out")
    (work / "fake").mkdir()               # a manifest without the list of its files is not enough
    (work / "fake" / "shapegen_project.json").write_text('{"format": "shapegen.project/1"}')
    (work / "fake" / "keep.txt").write_text("keep")
    assert_refused(capsys, work, ["render", "A.csv", "--target", "psoc5lp", "--out", "fake"], "--out")
    os.symlink(work / "mine", work / "mine_link")
    assert_refused(capsys, work, ["render", "A.csv", "--target", "psoc5lp", "--out", "mine_link"], "--out")


# --------------------------------------------------------------------------------------------
# Input policy (issue 18, "What to build" 1)
# --------------------------------------------------------------------------------------------

SHAPER_DOC = {"format": "shapegen.shaper/1",
              "impulses": [{"time_s": t, "amplitude": a} for t, a in ((0, 1), (0.5, -1), (1.0, 1))]}

BAD_DOCUMENTS = {
    "list.json": "[1, 2]",
    "null.json": "null",
    "string.json": '"impulses"',
    "number.json": "3",
    "deep.json": "[" * 100_000 + "]" * 100_000,
    "deep_object.json": '{"a": ' * 5000 + "1" + "}" * 5000,
    "nan.json": json.dumps({**SHAPER_DOC, "duration_s": float("nan")}),
    "overflow.json": json.dumps(SHAPER_DOC).replace('"time_s": 1.0', '"time_s": 1e400'),
    "infinite_band.json": json.dumps(SHAPER_DOC)[:-1] + ', "bands_hz": [[0.1, Infinity]]}',
    "huge_band.json": json.dumps({**SHAPER_DOC, "bands_hz": [[0.1, 1e300]]}),
    "huge_time.json": json.dumps({**SHAPER_DOC, "impulses": [{"time_s": 0, "amplitude": 1},
                                                             {"time_s": 1e300, "amplitude": -1},
                                                             {"time_s": 2e300, "amplitude": 1}]}),
    "long_field.csv": "amplitude,time_s\n1," + "0" * 140_000 + "\n",
    "not_utf8.csv": b"amplitude,time_s\n\xff\xfe,0\n",
    "big_int.json": '{"format": "shapegen.shaper/1", "impulses": [], "n": ' + "9" * 5000 + "}",
}


def _write(path: Path, content) -> Path:
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    return path


@pytest.mark.parametrize("name", sorted(BAD_DOCUMENTS))
@pytest.mark.parametrize("command", ["render", "emulate", "simulate", "convolve", "bench-upload",
                                     "serve"])
def test_a_malformed_shaper_file_is_one_line(work, capsys, name, command):
    _write(work / name, BAD_DOCUMENTS[name])
    argv = {"render": ["render", name, "--target", "psoc5lp", "--out", "fw"],
            "emulate": ["emulate", name],
            "simulate": ["simulate", name, "--length", "20", "--offset", "1.5"],
            "convolve": ["convolve", "A.csv", name],
            "bench-upload": ["bench", "--port", "loop://", "upload", name],
            "serve": ["emulate", "--serve", name]}[command]
    assert_refused(capsys, work, argv, name)


@pytest.mark.parametrize("kind", ["fifo", "zero", "urandom", "directory"])
@pytest.mark.parametrize("option", ["SHAPER", "--config", "--params", "--firmware"])
def test_a_file_that_is_not_regular_is_refused_at_once(work, capsys, kind, option):
    path = {"fifo": work / "pipe", "zero": Path("/dev/zero"), "urandom": Path("/dev/urandom"),
            "directory": work / "adir"}[kind]
    if kind == "fifo":
        os.mkfifo(path)
    if kind == "directory":
        path.mkdir()
    argv = {"SHAPER": ["render", path, "--target", "psoc5lp", "--out", "fw"],
            "--config": ["modes", "--config", path],
            "--params": ["emulate", "A.csv", "--params", path],
            "--firmware": ["emulate", "--firmware", path]}[option]
    if option == "--firmware" and kind != "directory":
        argv = ["build", path]
        option = "DIR"
    assert_refused(capsys, work, argv, option if option != "SHAPER" else str(path))


def test_an_oversized_shaper_file_is_refused_with_its_size(work, capsys):
    with open(work / "big.csv", "wb") as fh:
        fh.write(b"amplitude,time_s\n")
        fh.truncate(20 * 1024 * 1024)   # sparse: costs no disk
    err = assert_refused(capsys, work, ["render", "big.csv", "--target", "psoc5lp", "--out", "fw"], "big.csv")
    assert "MB" in err


@pytest.mark.parametrize("text,needle", [
    ("a = " + "[" * 5000 + "]" * 5000, "nested"),
    ("[psoc5lp]\ntimer_width_bits = 13\n", "timer_width_bits"),
    ("[payload]\ncontainer_mass_kg = 1e300\n", "container_mass_kg"),
    ("[payload]\ncontainer_mass_kg = 1e-300\n", "container_mass_kg"),
    ("[envelope]\nhoisting_length_m = [10.0, 1e308]\n", "hoisting_length_m"),
    ("[maneuver]\ntrolley_speed_m_s = inf\n", "trolley_speed_m_s"),
    ("[controller]\ndead_time_ms = 1e20\n", "dead_time_ms"),
    ("[disturbances]\njitter_us = 1e308\n", "jitter_us"),
    ("[shaper]\nbands_hz = [[0.1, 1e308]]\n", "bands_hz"),
])
def test_a_bad_config_file_is_one_line(work, capsys, text, needle):
    _write(work / "c.toml", text)
    assert_refused(capsys, work, ["modes", "--config", "c.toml"], needle)


@pytest.mark.parametrize("text,needle", [
    ("x = " + "[" * 5000 + "]" * 5000, "nested"),
    ("[timer]\njitter_us = 1e308\n", "jitter_us"),
    ("[crane]\nspeed_m_s = 1e308\n", "speed_m_s"),
    ("[lab]\npendulum_length_m = 1e-308\n", "pendulum_length_m"),
])
def test_a_bad_emulator_parameter_file_is_one_line(work, capsys, text, needle):
    _write(work / "p.toml", text)
    assert_refused(capsys, work, ["emulate", "A.csv", "--params", "p.toml"], needle)


def test_a_deep_manifest_is_one_line(work, capsys):
    _render(capsys, "A.csv", "fw")
    _write(work / "fw" / "shapegen_project.json", "[" * 100_000 + "]" * 100_000)
    assert_refused(capsys, work, ["emulate", "--firmware", "fw"], "shapegen_project.json")
    _write(work / "fw" / "shapegen_project.json", "[]")
    assert_refused(capsys, work, ["emulate", "--firmware", "fw"], "shapegen_project.json")


def test_a_csv_with_a_byte_order_mark_is_accepted(work, capsys):
    _write(work / "bom.csv", b"\xef\xbb\xbf" + LOW.read_bytes())
    rc, out, err = run(capsys, "convolve", "bom.csv", "B.csv", "--json")
    assert rc == 0, err
    plain = run(capsys, "convolve", "A.csv", "B.csv", "--json")[1]
    assert json.loads(out)["impulses"] == json.loads(plain)["impulses"]


# --------------------------------------------------------------------------------------------
# Ranges (issue 18, "What to build" 2): the audit's reproductions
# --------------------------------------------------------------------------------------------

MODES = ["modes", "--length", "20", "--offset", "1.5"]
RANGE_CASES = [
    (["modes", "--length", "1e308", "--offset", "1.5"], "--length"),
    (["modes", "--length", "1e-308", "--offset", "1.5"], "--length"),
    (MODES + ["--width", "1e308"], "--width"),
    (MODES + ["--container-mass", "1e-308"], "--container-mass"),
    (MODES + ["--g", "nan"], "--g"),
    (["design", "--shaper", "um-zv", "--freq", "1e308"], "--freq"),
    (["design", "--shaper", "um-zv", "--freq", "1e-308"], "--freq"),
    (["design", "--shaper", "um-zv", "--freq", "0.5", "--hold", "1e308"], "--hold"),
    (["design", "--band", "1e-308:1e308", "--vtol", "0.05"], "--band"),
    (["design", "--band", "0.1:0.2", "--min-interval", "1e308"], "--min-interval"),
    (["simulate", "A.csv", "--length", "20", "--offset", "1.5", "--hold", "1e308"], "--hold"),
    (["simulate", "A.csv", "--length", "20", "--offset", "1.5", "--distance", "1e308"], "--distance"),
    (["sweep", "--length", "10,1e308", "--offset", "1.5"], "--length"),
    (["emulate", "A.csv", "--hold", "1e308"], "--hold"),
    (["emulate", "A.csv", "--plant", "crane", "--length", "1e308"], "--length"),
    (["emulate", "A.csv", "--plant", "crane", "--offset", "1e308"], "--offset"),
    (["emulate", "A.csv", "--plant", "crane", "--speed", "1e308"], "--speed"),
    (["emulate", "A.csv", "--dead-time-ms", "1e308"], "--dead-time-ms"),
    (["emulate", "A.csv", "--jitter-us", "1e308"], "--jitter-us"),
    (["emulate", "A.csv", "--relay-operate-ms", "1e308"], "--relay-operate-ms"),
    (["emulate", "A.csv", "--relay-release-ms", "1e308"], "--relay-release-ms"),
    (["emulate", "A.csv", "--min-interval-ms", "1e308"], "--min-interval-ms"),
    (["emulate", "A.csv", "--runs", "1e308"], "--runs"),
    (["render", "A.csv", "--target", "psoc5lp", "--out", "fw", "--dead-time-ms", "1e308"], "--dead-time-ms"),
    (["render", "A.csv", "--target", "psoc5lp", "--out", "fw", "--dead-time-ms", "1e20"], "--dead-time-ms"),
    (["render", "A.csv", "--target", "psoc5lp", "--out", "fw", "--timer-width", "13"], "--timer-width"),
    (["render", "A.csv", "--target", "psoc5lp", "--out", "fw", "--tick-us", "1e308"], "--tick-us"),
    (["bench", "--port", "loop://", "--baud", "99999999999", "status"], "--baud"),
    (["emulate", "--serve", "A.csv", "--baud", "99999999999"], "--baud"),
]


@pytest.mark.parametrize("argv,needle", RANGE_CASES, ids=[" ".join(a[:1] + a[-2:]) for a, _ in RANGE_CASES])
def test_an_out_of_range_number_is_one_line_naming_the_option(work, capsys, argv, needle):
    assert_refused(capsys, work, argv, needle)


@pytest.mark.parametrize("option", ["--out", "--plot", "--csv", "--vcd", "--config", "--baud", "--target"])
def test_every_empty_value_is_an_error(work, capsys, option):
    argv = {"--out": ["convolve", "A.csv", "B.csv"], "--plot": ["emulate", "A.csv"],
            "--csv": ["simulate", "A.csv", "--length", "20", "--offset", "1.5"],
            "--vcd": ["emulate", "A.csv"], "--config": ["design", "--shaper", "um-zv", "--freq", "0.5"],
            "--baud": ["emulate", "--serve", "A.csv"], "--target": ["render", "A.csv", "--out", "fw"]}[option]
    assert_refused(capsys, work, argv + [option, ""], option)


@pytest.mark.parametrize("edit,needle", [
    (lambda m: m.pop("toggle_ticks"), "toggle_ticks"),
    (lambda m: m.update(toggle_ticks=[0, 5, 3]), "toggle_ticks"),
    (lambda m: m.update(dead_time_ticks=10**18), "dead_time_ticks"),
    (lambda m: m.update(min_safe_hold_ticks=-1), "min_safe_hold_ticks"),
    (lambda m: m.update(tick_us=0), "tick_us"),
])
@pytest.mark.parametrize("command", ["build", "emulate"])
def test_a_hand_edited_manifest_is_one_line(work, capsys, edit, needle, command):
    _render(capsys, "A.csv", "fw")
    path = work / "fw" / "shapegen_project.json"
    manifest = json.loads(path.read_text())
    edit(manifest)
    path.write_text(json.dumps(manifest))
    argv = ["build", "fw"] if command == "build" else ["emulate", "--firmware", "fw"]
    assert_refused(capsys, work, argv, needle)


def test_build_of_a_tree_without_sources_is_one_line(work, capsys):
    _render(capsys, "A.csv", "fw")
    (work / "bare").mkdir()
    (work / "bare" / "shapegen_project.json").write_bytes((work / "fw" / "shapegen_project.json").read_bytes())
    assert_refused(capsys, work, ["build", "bare"], "lacks")


# --------------------------------------------------------------------------------------------
# Generated values and files (hypothesis): the contract holds for whatever comes in
# --------------------------------------------------------------------------------------------

import tempfile  # noqa: E402

from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

GENERATED = settings(max_examples=25, derandomize=True, deadline=None, database=None,
                     suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

NUMBER_TEXT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(10**30), max_value=10**30).map(str),
    st.sampled_from(["", " ", "1e308", "-1e308", "1e-308", "-0", "0x10", "1_000", "nan", "-inf",
                     "1e400", "١٢", "0" * 5000, "1,", ",", ":", "1:2:3", "\x00"]),
    st.text(max_size=12),
)


@contextlib.contextmanager
def _scratch():
    """A fresh working directory per example (hypothesis reuses the test's fixtures)."""
    old = os.getcwd()
    with tempfile.TemporaryDirectory() as d:
        os.chdir(d)
        try:
            (Path(d) / "A.csv").write_bytes(LOW.read_bytes())
            yield Path(d)
        finally:
            os.chdir(old)


def _contract(capsys, root: Path, argv, names, outputs=()):
    """exit 0, or exit 2 with one line naming one of ``names``; a refusal changes nothing."""
    before = snapshot(root)
    rc, _out, err = run(capsys, *argv)
    assert rc in (0, 2), (argv, rc, err)
    if rc == 2:
        assert err.count("\n") == 1 and any(n in err for n in names), (argv, err)
        assert snapshot(root) == before, argv
    else:
        changed = set(snapshot(root)) - set(before)
        assert all(any(c == o or c.startswith(o + os.sep) for o in outputs) for c in changed), changed


OPTION_CASES = [
    # (base argv, option, names an error may give for that option)
    (["modes", "--length", "20", "--offset", "1.5"], "--length", ("--length",)),
    (["modes", "--length", "20", "--offset", "1.5"], "--offset", ("--offset",)),
    (["modes", "--length", "20", "--offset", "1.5"], "--height", ("--height", "--offset")),
    (["modes", "--length", "20", "--offset", "1.5"], "--container-mass", ("--container-mass",)),
    (["modes", "--length", "20", "--offset", "1.5", "--method", "multibody"], "--amplitude",
     ("--amplitude",)),
    (["sweep", "--offset", "1.5"], "--length", ("--length",)),
    (["design", "--shaper", "um-ei"], "--freq", ("--freq",)),
    (["design", "--shaper", "um-ei", "--freq", "0.5"], "--vtol", ("--vtol",)),
    (["design", "--shaper", "zvd", "--freq", "0.5"], "--damping", ("--damping",)),
    (["design", "--shaper", "um-zv", "--freq", "0.5"], "--tick-us", ("--tick-us",)),
    (["design", "--shaper", "um-zv", "--freq", "0.5"], "--hold", ("--hold",)),
    (["convolve", "A.csv", "A.csv"], "--damping", ("--damping",)),
    (["render", "A.csv", "--target", "psoc5lp", "--out", "fw"], "--tick-us", ("--tick-us",)),
    (["render", "A.csv", "--target", "psoc5lp", "--out", "fw"], "--dead-time-ms", ("--dead-time-ms",)),
    (["render", "A.csv", "--target", "psoc5lp", "--out", "fw"], "--timer-width", ("--timer-width",)),
    (["render", "A.csv", "--target", "s7-200", "--out", "fw"], "--tick-us", ("--tick-us",)),
    (["emulate", "A.csv", "--runs", "1"], "--seed", ("--seed",)),
    # (--runs is left to the range and budget cases: a valid count can be a minutes-long study)
    (["emulate", "A.csv"], "--jitter-us", ("--jitter-us",)),
    (["bench", "--port", "loop://", "status"], "--baud", ("--baud", "--port")),
]


@pytest.mark.parametrize("base,option,names", OPTION_CASES,
                         ids=[f"{b[0]} {o}" for b, o, _ in OPTION_CASES])
def test_generated_option_values_keep_the_contract(capsys, base, option, names):
    @GENERATED
    @given(value=NUMBER_TEXT)
    def check(value):
        if "\x00" in value:
            value = value.replace("\x00", "")
        with _scratch() as root:
            argv = (base[:-1] + [option, value] + base[-1:]) if base[0] == "bench" else base + [option, value]
            _contract(capsys, root, argv, names, outputs=("fw",))
    check()


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.floats(allow_nan=False) | st.integers() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=20)
SHAPER_LIKE = st.fixed_dictionaries(
    {"format": st.sampled_from(["shapegen.shaper/1", "x"]),
     "impulses": st.lists(st.fixed_dictionaries({"time_s": JSON_VALUES | st.floats(0, 1e300),
                                                 "amplitude": st.sampled_from([1, -1, 0.5]) | JSON_VALUES}),
                          max_size=5)},
    optional={"bands_hz": JSON_VALUES, "design": JSON_VALUES})
SHAPER_FILES = st.one_of(
    st.binary(max_size=300),
    st.text(max_size=300),
    JSON_VALUES.map(json.dumps),
    SHAPER_LIKE.map(json.dumps),
    st.lists(st.tuples(st.sampled_from(["1", "-1", "x", ""]), NUMBER_TEXT), max_size=6).map(
        lambda rows: "amplitude,time_s\n" + "".join(f"{a},{t}\n" for a, t in rows)),
)


@pytest.mark.parametrize("suffix", [".json", ".csv"])
def test_generated_shaper_files_keep_the_contract(capsys, suffix):
    @GENERATED
    @given(content=SHAPER_FILES)
    def check(content):
        with _scratch() as root:
            _write(root / f"s{suffix}", content)
            _contract(capsys, root, ["convolve", "A.csv", f"s{suffix}", "--out", "c.json"],
                      (f"s{suffix}",), outputs=("c.json",))
    check()


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(repr(v), repr(v))
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(v) if isinstance(v, str) else str(v)


def _numeric_keys():
    from shapegen.settings.config import SCHEMA
    return [k for k in SCHEMA if k.kind in ("float", "int", "range", "floats")]


CONFIG_VALUES = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                          st.integers(min_value=-(10**20), max_value=10**20),
                          st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=3),
                          st.text(max_size=5), st.booleans())


def test_generated_config_values_keep_the_contract(capsys):
    keys = _numeric_keys()

    @GENERATED
    @given(key=st.sampled_from(keys), value=CONFIG_VALUES)
    def check(key, value):
        with _scratch() as root:
            _write(root / "c.toml", f"[{key.section}]\n{key.name} = {_toml_value(value)}\n")
            _contract(capsys, root, ["modes", "--config", "c.toml"],
                      (key.name, "offset_m", "c.toml"))
    check()


def test_generated_emulator_parameter_values_keep_the_contract(capsys):
    from emulator.params import default_params
    leaves = [(s, k) for s, table in default_params().items() if isinstance(table, dict)
              for k, v in table.items() if isinstance(v, (int, float)) and not isinstance(v, bool)]

    @GENERATED
    @given(leaf=st.sampled_from(leaves), value=CONFIG_VALUES)
    def check(leaf, value):
        section, key = leaf
        with _scratch() as root:
            _write(root / "p.toml", f"[{section}]\n{key} = {_toml_value(value)}\n")
            # A refusal is what is checked here: a valid file is not run (that is the emulator's tests).
            before = snapshot(root)
            rc, _o, err = run(capsys, "emulate", "A.csv", "--params", "p.toml", "--runs", "0")
            assert rc == 2 and err.count("\n") == 1 and ("--params" in err or "--runs" in err), err
            assert snapshot(root) == before
    check()


# --------------------------------------------------------------------------------------------
# Work budgets and progress (issue 18, "What to build" 3 and 4)
# --------------------------------------------------------------------------------------------

def _alternating_csv(path: Path, n: int) -> Path:
    return _write(path, "amplitude,time_s\n" + "".join(f"{1 if i % 2 == 0 else -1},{0.1 * i:.3f}\n"
                                                       for i in range(n)))


GRID_1000 = ",".join(f"{10 + 0.01 * i:.2f}" for i in range(1000))
BUDGET_CASES = [
    (["convolve"] + [f"f{i}.csv" for i in range(5)], "FILE"),
    (["sweep", "--length", GRID_1000, "--offset", GRID_1000], "--length"),
    (["simulate", "A.csv", "--length", GRID_1000, "--offset", "1.5"], "--length"),
    (["emulate", "A.csv", "--runs", "100000", "--plant", "crane"], "--runs"),
    (["emulate", "A.csv", "--runs", "5000", "--plant", "lab"], "--runs"),
    (["emulate", "A.csv", "--hold", "3600", "--tick-us", "10"], "--hold"),
    (["design", "--vtol", "0.05"] + [f"--band={0.1 * k:.1f}:{0.1 * k + 0.01:.2f}" for k in range(1, 6)], "--band"),
    (["design", "--shaper", "um-ei"] + [f"--freq={0.1 * k:.1f}" for k in range(1, 9)], "--freq"),
    (["simulate", "A.csv", "--length", "20", "--offset", "1.5", "--distance", "5000", "--speed", "0.001"],
     "--distance"),
]


@pytest.mark.parametrize("argv,needle", BUDGET_CASES, ids=[" ".join(a[:2]) for a, _ in BUDGET_CASES])
def test_a_job_over_its_work_budget_is_refused_with_the_estimate(work, capsys, argv, needle):
    for i in range(5):
        _alternating_csv(work / f"f{i}.csv", 101)
    err = assert_refused(capsys, work, argv, needle)
    assert "about" in err or "outside" in err


def test_force_starts_a_job_over_the_budget(work, capsys, monkeypatch):
    from shapegen.settings import config
    monkeypatch.setitem(config.WORK_BUDGETS, "convolution_impulse_products", (10, "impulse products"))
    assert_refused(capsys, work, ["convolve", "A.csv", "B.csv"], "--force")
    rc, out, err = run(capsys, "convolve", "A.csv", "B.csv", "--force", "--json")
    assert rc == 0 and json.loads(out)["impulses"], err


def _failing_late(monkeypatch, ticks: int):
    """A sweep that reports progress, then fails (a disk that fills at the last write)."""
    from shapegen.dynamics import envelope
    from shapegen.errors import UserError
    from shapegen.progress import Counter

    def sweep(*args, **kwargs):
        c = Counter("sweep (multibody)", ticks)
        for i in range(1, ticks + 1):
            c.update(i)
        raise UserError("--csv: cannot write out.csv (No space left on device)")
    monkeypatch.setattr(envelope, "frequency_sweep", sweep)


@pytest.mark.parametrize("mode", ["held", "tty"])
def test_a_late_error_is_the_only_line_on_stderr(work, capsys, monkeypatch, mode):
    from shapegen import progress
    monkeypatch.setattr(progress._Stream, "_mode", staticmethod(lambda: mode))
    _failing_late(monkeypatch, 40)
    rc, _out, err = run(capsys, "sweep", "--length", "10,20", "--offset", "1.5", "--method", "multibody")
    assert rc == 2 and err.count("\n") == 1
    visible = err.split("\r")[-1]            # what a terminal shows once the line is erased
    assert visible.startswith("\x1b[K") or visible.startswith("shapegen")
    assert visible.replace("\x1b[K", "").startswith("shapegen sweep: error: --csv")


def test_progress_is_reported_every_5_percent(monkeypatch, capsys):
    from shapegen import progress
    monkeypatch.setattr(progress._Stream, "_mode", staticmethod(lambda: "held"))
    c = progress.Counter("t", 1000)
    for i in range(1, 1001):
        c.update(i)
    progress.finish(success=True)
    lines = capsys.readouterr().err.splitlines()
    done = [int(line.split()[1].split("/")[0]) for line in lines]
    assert len(lines) == 20 and max(b - a for a, b in zip([0] + done, done)) <= 50 and done[-1] == 1000


def test_the_documented_ranges_are_the_enforced_ones():
    from shapegen.settings.config import RANGES, WORK_BUDGETS
    doc = (Path(__file__).resolve().parent.parent / "docs" / "reliability.md").read_text(encoding="utf-8")
    rows = {}
    for line in doc.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 6 and cells[0].startswith("`") and cells[0] != "`parameter`":
            rows[cells[0].strip("`")] = (float(cells[1]), float(cells[2]))
    assert rows == {k: (float(lo), float(hi)) for k, (lo, hi, _u, _w) in RANGES.items()}
    for name, (cap, _unit) in WORK_BUDGETS.items():
        assert f"| `{name}` | {cap:,} |" in doc


def test_a_non_finite_result_is_one_line_never_printed(tmp_path):
    from shapegen.cli import emit_json
    from shapegen.errors import UserError
    from shapegen.fileio import write_json_atomic
    with pytest.raises(UserError, match=r"rows\[1\]\.f2_hz"):
        emit_json({"rows": [{"f2_hz": 0.5}, {"f2_hz": float("nan")}]})
    with pytest.raises(UserError, match="^out: ") as err:   # the library names its parameter
        write_json_atomic(tmp_path / "r.json", {"v": float("inf")})
    assert err.value.param == "out"
    assert list(tmp_path.iterdir()) == []
