"""The bench link's C compiles warning-free for the Cortex-M3 against the PSoC component API as
PSoC Creator declares it (cytypes: uint32 is unsigned long there), and cppcheck finds nothing."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from bench_support import render

TARGET_PROJECT_H = """\
/* What PSoC Creator's project.h brings for the bench link (cytypes.h, UART.h, EEPROM.h). */
#ifndef PROJECT_H
#define PROJECT_H
typedef unsigned char uint8;
typedef unsigned short uint16;
typedef unsigned long uint32;
typedef uint32 cystatus;
#define CYRET_SUCCESS (0x00u)
#define UART_RX_STS_OVERRUN (0x10u)
#define UART_RX_STS_SOFT_BUFF_OVER (0x80u)
void UART_Start(void);
uint8 UART_GetRxBufferSize(void);
uint8 UART_ReadRxData(void);
uint8 UART_ReadRxStatus(void);
void UART_PutArray(const uint8 string[], uint8 byteCount);
void EEPROM_Start(void);
uint8 EEPROM_ReadByte(uint16 address);
cystatus EEPROM_Write(const uint8 * rowData, uint8 rowNumber);
cystatus EEPROM_UpdateTemperature(void);
#endif
"""
FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]
# The bench link's C files in an unscheduled tree (a scheduled one adds bench_schedule.c).
BENCH_SOURCES = {"bench_link.c", "bench_tick.c", "bench_table.c", "bench_store.c"}


@pytest.fixture(scope="module")
def tree(tmp_path_factory, reference_dir):
    fw = render(reference_dir / "table_4_convolved_command.csv", tmp_path_factory.mktemp("b") / "fw")
    tgt = tmp_path_factory.mktemp("target")
    (tgt / "project.h").write_text(TARGET_PROJECT_H)
    return fw, tgt


@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="arm-none-eabi-gcc not installed")
def test_bench_link_builds_for_cortex_m3(tree, tmp_path):
    fw, tgt = tree
    sources = sorted(fw.glob("bench_*.c"))
    assert {p.name for p in sources} == BENCH_SOURCES
    for src in sources:
        proc = subprocess.run(["arm-none-eabi-gcc", "-mcpu=cortex-m3", "-mthumb", "-Os", *FLAGS, f"-I{tgt}",
                               f"-I{fw}", "-c", str(src), "-o", str(tmp_path / "b.o")],
                              capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        assert proc.stderr == ""


def test_host_stubs_build_strict(tree, tmp_path):
    fw, _ = tree
    for src in ("host/host_uart.c", "host/host_eeprom.c", *sorted(BENCH_SOURCES)):
        proc = subprocess.run(["gcc", *FLAGS, f"-I{fw}", f"-I{fw / 'host'}", "-c", str(fw / src), "-o",
                               str(tmp_path / "x.o")], capture_output=True, text=True)
        assert proc.returncode == 0 and proc.stderr == "", proc.stderr


@pytest.mark.skipif(shutil.which("cppcheck") is None, reason="cppcheck not installed")
def test_cppcheck_is_clean(tree):
    fw, tgt = tree
    proc = subprocess.run(["cppcheck", "--quiet", "--error-exitcode=1", "--std=c99",
                           "--enable=warning,style,performance,portability", "--inline-suppr",
                           f"-I{tgt}", f"-I{fw}", *(str(fw / n) for n in sorted(BENCH_SOURCES)),
                           str(fw / "host" / "host_uart.c"),
                           str(fw / "host" / "host_eeprom.c")], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stderr.strip() == "", proc.stderr


def test_c_and_python_agree_on_opcodes_results_and_flags():
    """One protocol, two implementations: the numbers in bench_internal.h/bench_link.h are the ones
    shapegen.bench.protocol uses (a drift would be a silent protocol break)."""
    import re
    from pathlib import Path

    from shapegen.bench import protocol as P
    from shapegen.firmware.psoc5lp import template_dir
    c = (Path(template_dir()) / "bench_internal.h").read_text()
    h = (Path(template_dir()) / "bench_link.h").read_text()
    ops = {m[0]: int(m[1], 0) for m in re.findall(r"OP_([A-Z_]+) = (0x[0-9A-Fa-f]+)", c)}
    assert ops == {op.name: op.value for op in P.Op}
    results = {m[0]: int(m[1]) for m in re.findall(r"R_([A-Z_]+) = (\d+)", c)}
    assert results == {r.name: r.value for r in P.Result}
    flags = {m[0]: int(m[1], 0) for m in re.findall(r"#define BENCH_FLAG_([A-Z_]+)\s+(0x[0-9A-Fa-f]+)u", h)}
    assert flags == {name[5:]: getattr(P, name) for name in dir(P) if name.startswith("FLAG_")}
    naks = {m[0]: int(m[1]) for m in re.findall(r"NAK_([A-Z]+) = (\d+)", c)}
    assert naks == {r.name: r.value for r in P.NakReason}
    assert int(re.search(r"#define TRACE_CHUNK (\d+)u", c)[1]) == P.TRACE_CHUNK
    assert int(re.search(r"#define TABLE_CHUNK (\d+)u", c)[1]) == P.TABLE_READ_CHUNK
    assert int(re.search(r"#define BENCH_PROTOCOL_MAJOR (\d+)u", h)[1]) == P.PROTOCOL_MAJOR
    assert int(re.search(r"#define BENCH_PROTOCOL_MINOR (\d+)u", h)[1]) == P.PROTOCOL_MINOR
