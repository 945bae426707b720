"""No code injection through templates (issue 17 item 1): every string a shaper document or a
manifest carries reaches the C and STL sources only as escaped comment text, and every code
position of every template goes through a validating marker filter."""

from __future__ import annotations

import json
import random
import re
import shutil
from pathlib import Path

import pytest

from shapegen.errors import UserError
from shapegen.firmware import templates_root
from shapegen.firmware.render import render_tree
from shapegen.firmware.templating import (C_MARKERS, STL_MARKERS, c_environment, c_text,
                                          stl_environment, stl_text)


# The reproductions: C that runs at load time of the host library, and an STL network
# that switches the run output on before the press.
HOSTILE_C = ('um-ei\n */\n#include <stdlib.h>\n__attribute__((constructor)) static void x(void)'
             '{ system("id > PWNED"); }\n/*')
HOSTILE_STL = "x\r\nBEGIN\r\nNetwork 1\r\nLD     SM0.0\r\n=      Q0.0\r\n//"
NASTY = [HOSTILE_C, HOSTILE_STL, "a\\", '"??/', "??=define", "\x00\x1b[2J\x7f", "Käthe \u2603 \u2028",
         "/* nested", "*/", "*//*", "/*/", "x" * 5000, "\r", "trailing\\"]

TIMES, AMPS = [0.0, 0.3, 0.7], [1.0, -1.0, 1.0]


def _c_inert(text: str) -> bool:
    return (all(" " <= ch <= "~" for ch in text) and not any(s in text for s in ("*/", "/*", "??"))
            and "\\" not in text and '"' not in text)


@pytest.mark.parametrize("value", NASTY)
def test_escapers_give_one_inert_line(value):
    assert _c_inert(c_text(value)), repr(c_text(value))
    s = stl_text(value)
    assert all(" " <= ch <= "~" for ch in s), repr(s)
    assert len(c_text(value)) <= 200 and len(s) <= 200


def test_escapers_on_random_strings():
    rng = random.Random(17)
    alphabet = "*/?\\\"'\n\r\t\x00 aZ9_#{}()\u00e9\u2603"
    for _ in range(3000):
        v = "".join(rng.choice(alphabet) for _ in range(rng.randint(0, 40)))
        assert _c_inert(c_text(v)), repr(v)
        assert all(" " <= ch <= "~" for ch in stl_text(v)), repr(v)
    # the plain text of a benign name is kept as it is
    assert c_text("um-ei 0.5 Hz, lab rig (2024)") == "um-ei 0.5 Hz, lab rig (2024)"
    assert stl_text("um-ei 0.5 Hz") == "um-ei 0.5 Hz"


# ---------------------------------------------------------------- every code position is marked
def _c_expressions(text: str):
    """(expression, context) of each ``{{ }}`` of a C template: code, comment or string."""
    out, i, state = [], 0, "code"
    while i < len(text):
        two = text[i:i + 2]
        if two in ("{%", "{#"):
            i = text.index("%}" if two == "{%" else "#}", i) + 2
            continue
        if two == "{{":
            j = text.index("}}", i)
            out.append((text[i + 2:j].strip(), state))
            i = j + 2
            continue
        ch = text[i]
        if state == "code":
            if two in ("/*", "//"):
                state, i = ("comment" if two == "/*" else "line"), i + 2
                continue
            state = {'"': "string", "'": "char"}.get(ch, state)
        elif state == "comment" and two == "*/":
            state, i = "code", i + 2
            continue
        elif state == "line" and ch == "\n":
            state = "code"
        elif state in ("string", "char"):
            if ch == "\\":
                i += 2
                continue
            if ch == ('"' if state == "string" else "'"):
                state = "code"
        i += 1
    return out


def _last_filter(expr: str) -> str:
    m = re.search(r"\|\s*(\w+)\s*(\([^|]*\))?\s*$", expr)
    return m.group(1) if m else ""


def test_every_c_code_position_has_a_marker():
    templates = [p for p in templates_root().rglob("*.j2") if "s7-200" not in p.parts]
    assert len(templates) >= 8
    checked = 0
    for path in templates:
        for expr, ctx in _c_expressions(path.read_text(encoding="utf-8")):
            if ctx in ("code", "char"):
                checked += 1
                assert _last_filter(expr) in C_MARKERS, f"{path.name}: {{{{ {expr} }}}} in C code"
    assert checked > 50


def test_every_stl_code_position_has_a_marker():
    checked = 0
    for path in (templates_root() / "s7-200").glob("*.j2"):
        for line in path.read_text(encoding="utf-8").splitlines():
            if line.startswith("TITLE="):
                continue                                   # a title is text, escaped by default
            code = line.split("//", 1)[0]
            for expr in re.findall(r"\{\{(.*?)\}\}", code):
                checked += 1
                assert _last_filter(expr) in STL_MARKERS, f"{path.name}: {{{{ {expr} }}}} in STL code"
    assert checked > 50


def test_markers_refuse_what_they_do_not_validate(tmp_path):
    (tmp_path / "t.j2").write_text("void {{ name|c_ident }}(void);{{ n|c_uint }}/* {{ text }} */")
    env = c_environment(tmp_path)
    assert env.get_template("t.j2").render(name="Pin_Run", n=3, text="*/ x") == \
        "void Pin_Run(void);3/* *_/ x */"
    for bad in ({"name": "a(); system(\"x\")", "n": 1, "text": ""},
                {"name": "a", "n": "1); system(0", "text": ""},
                {"name": "a", "n": True, "text": ""}, {"name": "a", "n": -1, "text": ""}):
        with pytest.raises(UserError):
            env.get_template("t.j2").render(**bad)
    (tmp_path / "s.j2").write_text("LD     {{ a|stl_operand }} // {{ text }}")
    env = stl_environment(tmp_path)
    assert env.get_template("s.j2").render(a="I0.3", text="x\r\n= Q0.0") == "LD     I0.3 // x__= Q0.0"
    with pytest.raises(UserError):
        env.get_template("s.j2").render(a="I0.3\r\n=      Q0.0", text="")


# ---------------------------------------------------------------- hostile metadata, both targets
def _render(out: Path, target: str, kind: str, source: str, extra: str) -> None:
    meta = {"kind": kind, "design": {"kind": kind, "freqs_hz": [0.5]}, "source": source,
            "name": extra, "notes": extra, "description": extra}
    render_tree(TIMES, AMPS, meta, target, 1000, out, source=source)


@pytest.mark.parametrize("target", ["psoc5lp", "s7-200"])
@pytest.mark.parametrize("hostile", [HOSTILE_C, HOSTILE_STL, "x" * 5000 + "*/", "\u2603??/\\\""])
def test_hostile_metadata_changes_only_the_escaped_comment(tmp_path, target, hostile):
    kind, source = "KIND<" + hostile + ">", "SRC<" + hostile + ">"
    _render(tmp_path / "benign", target, "BENIGN-KIND", "BENIGN-SOURCE", "notes")
    _render(tmp_path / "hostile", target, kind, source, hostile)
    esc = stl_text if target == "s7-200" else c_text
    sources = sorted(p.relative_to(tmp_path / "benign") for p in (tmp_path / "benign").rglob("*")
                     if p.suffix in (".c", ".h", ".awl"))
    assert sources
    assert sorted(p.relative_to(tmp_path / "hostile") for p in (tmp_path / "hostile").rglob("*")
                  if p.suffix in (".c", ".h", ".awl")) == sources
    mentioned = 0
    for rel in sources:
        benign = (tmp_path / "benign" / rel).read_bytes()
        got = (tmp_path / "hostile" / rel).read_bytes()
        mentioned += esc(kind).encode() in got
        undone = got.replace(esc(kind).encode(), b"BENIGN-KIND").replace(esc(source).encode(),
                                                                         b"BENIGN-SOURCE")
        assert undone == benign, rel
    assert mentioned >= 1          # the kind does reach a comment (escaped), it is not dropped
    # the manifest keeps the document's strings exactly (JSON is its own escaping)
    man = json.loads((tmp_path / "hostile" / "shapegen_project.json").read_text(encoding="utf-8"))
    assert man["provenance"]["shaper_kind"] == kind


# ---------------------------------------------------------------- the real thing: build + emulate
def _shapegen(cli, *args, cwd):
    """``shapegen ARGS`` through the test's ``cli`` runner (a process's result: exit status,
    fd-level output; the compiler and the emulated firmware run in processes of their own)."""
    return cli(*map(str, args), cwd=cwd, timeout=300)


def _hostile_doc(path: Path, kind: str) -> Path:
    doc = {"format": "shapegen.shaper/1", "kind": kind, "source": kind, "notes": kind,
           "design": {"kind": kind, "freqs_hz": [0.5]},
           "impulses": [{"time_s": t, "amplitude": a} for t, a in zip(TIMES, AMPS)]}
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no host C compiler")
def test_hostile_psoc_tree_builds_and_emulates_without_running_anything(tmp_path, cli):
    pwned = tmp_path / "PWNED"
    payload = HOSTILE_C.replace("id > PWNED", f"id > {pwned}")
    shaper = _hostile_doc(tmp_path / "hostile.json", payload)
    r = _shapegen(cli, "render", shaper, "--target", "psoc5lp", "--out", tmp_path / "fw", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = _shapegen(cli, "emulate", "--firmware", tmp_path / "fw", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = _shapegen(cli, "emulate", shaper, "--target", "psoc5lp", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert [e["time_s"] for e in json.loads(r.stdout)["edges"]][:3] == [0.0, 0.3, 0.7]
    if shutil.which("arm-none-eabi-gcc"):
        r = _shapegen(cli, "build", tmp_path / "fw", "--json", cwd=tmp_path)
        assert r.returncode == 0, r.stderr
    assert not pwned.exists() and not (tmp_path / "fw" / "PWNED").exists()


def test_hostile_s7_listing_keeps_the_run_output_off_until_the_press(tmp_path, cli):
    shaper = _hostile_doc(tmp_path / "hostile.json", HOSTILE_STL)
    for strategy in ("interrupt", "scan"):
        r = _shapegen(cli, "emulate", shaper, "--target", "s7-200", "--s7-timing", strategy, "--json",
                      cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        edges = json.loads(r.stdout)["edges"]
        assert edges[0]["level"] == 1 and edges[0]["time_s"] >= 0.0, edges[:2]


@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="arm-none-eabi toolchain missing")
def test_hand_edited_manifest_pin_is_refused_by_build(tmp_path, cli):
    r = _shapegen(cli, "render", _hostile_doc(tmp_path / "s.json", "um"), "--target", "psoc5lp",
                  "--out", tmp_path / "fw", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    man_path = tmp_path / "fw" / "shapegen_project.json"
    man = json.loads(man_path.read_text())
    man["psoc5lp"]["pins"]["run"] = 'Pin_Run; int x(void){ return system("id > PWNED"); } int y'
    man_path.write_text(json.dumps(man))
    r = _shapegen(cli, "build", tmp_path / "fw", cwd=tmp_path)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "C identifier" in r.stderr and not (tmp_path / "PWNED").exists()


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no host C compiler")
def test_a_hostile_file_name_is_only_comment_text(tmp_path, cli):
    # The shaper's path becomes provenance.source: a directory "*" and a file name with a
    # newline and a preprocessor line are legal on Linux.
    d = tmp_path / "a*"
    d.mkdir()
    shaper = _hostile_doc(d / "x\n#error injected\n.json", "um-ei")
    r = _shapegen(cli, "render", shaper, "--target", "psoc5lp", "--out", tmp_path / "fw", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    header = (tmp_path / "fw" / "shaper_table.h").read_text(encoding="utf-8")
    assert not any(line.startswith("#error") for line in header.splitlines())
    assert c_text(str(shaper)) in header
    r = _shapegen(cli, "emulate", "--firmware", tmp_path / "fw", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr          # the tree compiles: the name is inert text
