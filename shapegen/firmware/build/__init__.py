"""``shapegen build DIR``: compile a rendered psoc5lp tree for the host and for the Cortex-M3,
report the target image's size and the measured worst-case instruction counts.

The host build compiles every source, main.c included, against the host stub of the PSoC
API (host/project.h) and links an executable: the firmware as a whole is valid C99 under
``gcc -std=c99 -Wall -Wextra -Werror -pedantic``. The Cortex-M3 build and the measurement
are in :mod:`shapegen.firmware.build.cortexm3`.
"""

from __future__ import annotations

import subprocess
import tempfile
from pathlib import Path

from shapegen.errors import UserError
from shapegen.firmware.build import cortexm3
from shapegen.firmware.build.host import LIB_COMPILE_FLAGS, HostBuildError, include_dirs, link_host, run_host_cc
from shapegen.firmware.render import MANIFEST, check_manifest_numbers, load_manifest

# The contract's keys (../shared/docs/interfaces.md), then the whole-ISR figures: the two
# *_isr_worst_instructions are the tick handlers (sg_core_tick_bits / fir_shaper_tick), the
# part the two implementations differ in; *_isr_total_worst_instructions are the whole ISRs
# (timer status, pin I/O through the component API, the handler, the bench link's hooks).
RESULT_KEYS = ("host_ok", "cortex_m3_ok", "text_bytes", "data_bytes", "bss_bytes",
               "tick_isr_worst_instructions", "fir_isr_worst_instructions",
               "tick_isr_total_worst_instructions", "fir_isr_total_worst_instructions")


def host_build(tree: Path, work: Path) -> tuple[bool, str]:
    """Compile and link the whole tree (main.c and host/ included) on the host; the
    executable comes from the build cache when this content was built before (and its
    objects when the units were)."""
    sources = sorted(tree.glob("*.c")) + sorted((tree / "host").glob("*.c"))
    try:
        # The library's compile flags (-fPIC links into an executable too): the executable
        # shares every object but main.o with the tree's host library.
        link_host("host-exe", sources, include_dirs(tree), LIB_COMPILE_FLAGS, [], suffix=".firmware-host")
    except HostBuildError as exc:
        return False, exc.log
    return True, ""


# main.c starts the tick interrupt only if sg_table_verify(&sg_default_table) holds; this
# asks the tree's own C the same question, with the parts of the answer.
_TABLE_CHECK = r"""
#include <stdio.h>
#include "shaper_table.h"
int main(void)
{
    const sg_table_t *t = &sg_default_table;
    printf("%d %u %u %d %lu %lu\n", sg_table_verify(t) ? 1 : 0, (unsigned)t->crc,
           (unsigned)sg_table_crc(t->toggle_ticks, t->count),
           sg_table_valid(t->toggle_ticks, t->count) ? 1 : 0,
           (unsigned long)t->min_safe_hold_ticks,
           (unsigned long)(sg_table_valid(t->toggle_ticks, t->count)
                           ? sg_table_min_safe_hold(t->toggle_ticks, t->count) : 0u));
    return 0;
}
"""


_SCHEDULE_CHECK = r"""
#include <stdio.h>
#include "shaper_schedule_table.h"
int main(void)
{
    const sg_schedule_config_t *s = &sg_default_schedule;
    unsigned i;
    for (i = 0u; i <= s->segments; i++) {
        const sg_table_t *t = s->tables[i];
        if (!sg_table_verify(t)) {
            printf("%u %u %u\n", i, (unsigned)t->crc, (unsigned)sg_table_crc(t->toggle_ticks, t->count));
            return 0;
        }
    }
    for (i = 1u; i <= s->segments; i++) {
        if (s->bounds_mm[i] <= s->bounds_mm[i - 1u]) {
            printf("%u 0 0\n", 1000u + i);
            return 0;
        }
    }
    printf("ok\n");
    return 0;
}
"""


def _run_check(tree: Path, work: Path, name: str, source: str, tree_files) -> list[str] | None:
    """Compile the check program ``source`` with the tree's ``tree_files`` and run it; its
    output words, or None when it does not compile (the host build reports the compiler's
    diagnostics)."""
    check = work / f"{name}.c"
    check.write_text(source, encoding="ascii")
    exe = work / name
    proc = run_host_cc(["-std=c99", "-O1", *(f"-I{i}" for i in include_dirs(tree)),
                        *(str(tree / f) for f in tree_files), str(check), "-o", str(exe)])
    if proc.returncode != 0:
        return None
    return subprocess.run([str(exe)], capture_output=True, text=True, timeout=60).stdout.split()


def schedule_problem(tree: Path, work: Path, option: str = "DIR") -> str | None:
    """For a scheduled tree: why sg_schedule_init() would refuse the schedule (a segment's
    table that does not verify, boundaries that do not increase), as one line naming the
    segment; None when it would start."""
    if not (tree / "shaper_schedule_table.h").is_file():
        return None
    out = _run_check(tree, work, "schedule_check", _SCHEDULE_CHECK,
                     ("shaper_core.c", "shaper_table.c", "shaper_schedule_table.c"))
    if out is None or out == ["ok"]:
        return None
    index, declared, computed = (int(x) for x in out)
    where = f"{option} {tree}: shaper_schedule_table.h"
    if index > 1000:
        why = f"segment {index - 1000}: its boundaries in SG_SCHEDULE_BOUNDS_MM_INIT do not increase"
    elif index == 0:
        why = "the fallback (sg_default_table) does not verify"
    elif declared != computed:
        why = (f"segment {index}: SG_SEGMENT_{index}_CRC 0x{declared:04X} is stale, the instants' "
               f"CRC is 0x{computed:04X}")
    else:
        why = (f"segment {index}: its table does not verify (shape or SG_SEGMENT_{index}_MIN_SAFE_HOLD)")
    return f"{where}: {why}, so main.c would never start the tick interrupt; re-render it"


def table_problem(tree: Path, work: Path, option: str = "DIR") -> str | None:
    """Why the compiled-in table would not verify at start-up (main.c would never start the
    tick interrupt), as one line; None when it verifies. Compiled and run on the host."""
    out = _run_check(tree, work, "table_check", _TABLE_CHECK, ("shaper_core.c", "shaper_table.c"))
    if out is None:
        return None
    verified, declared, computed, valid, hold, hold_computed = (int(x) for x in out)
    if verified:
        return None
    where = f"{option} {tree}: the compiled-in table in shaper_table.h does not verify"
    if not valid:
        why = ("its instants are not a toggle table (odd count <= SG_TABLE_CAPACITY, t0 = 0, "
               "strictly increasing, below 2^31 ticks)")
    elif declared != computed:
        why = f"SG_TABLE_CRC 0x{declared:04X} is stale, the instants' CRC is 0x{computed:04X}"
    elif hold != hold_computed:
        why = f"SG_MIN_SAFE_HOLD_TICKS {hold} is not the table's minimum safe hold {hold_computed}"
    else:
        why = "the last instant plus the minimum safe hold exceeds 2^31 - 1 ticks"
    return f"{where} ({why}), so main.c would never start the tick interrupt; re-render it"


def build(directory, option: str = "DIR") -> tuple[dict, dict]:
    """Build and measure ``directory``; returns (result with exactly RESULT_KEYS, details).

    ``details`` holds the diagnostics of a failed build and the full measurement (means,
    whole-ISR counts, FIR image size) for the human summary and the benchmarks.

    Parameters
    ----------
    directory : str or Path
        A rendered psoc5lp tree.
    option : str
        How errors name the directory.

    Returns
    -------
    result : dict
        Exactly the keys of interfaces.md (``host_ok``, ``cortex_m3_ok``, sizes, the two
        worst-case instruction counts).
    details : dict
        Diagnostics and the full measurement.
    """
    tree = Path(directory)
    manifest = load_manifest(tree, option, check_numbers=False)
    if manifest.get("target") != "psoc5lp":
        raise UserError(f"{option}: {tree} was rendered for {manifest.get('target')!r}; "
                        f"shapegen build compiles psoc5lp trees", param=option)
    check_manifest_numbers(manifest, f"{option} {tree / MANIFEST}")
    listed = manifest.get("files") if isinstance(manifest.get("files"), list) else []
    sources = sorted({str(f) for f in listed if str(f).endswith((".c", ".h"))}
                     | {"main.c", "shaper_core.c", "shaper_table.c", "shaper_core.h", "shaper_table.h"})
    missing = [f for f in sources if not (tree / f).is_file()]
    if missing:
        raise UserError(f"{option}: {tree} lacks {len(missing)} of its sources ({', '.join(missing[:3])}"
                        f"{' ...' if len(missing) > 3 else ''}); re-render it", param=option)
    result = dict.fromkeys(RESULT_KEYS)
    details: dict = {}
    with tempfile.TemporaryDirectory(prefix="shapegen-build-") as tmp:
        work = Path(tmp)
        result["host_ok"], details["host_log"] = host_build(tree, work)
        problem = table_problem(tree, work, option) if result["host_ok"] else None
        if problem is None and result["host_ok"]:
            problem = schedule_problem(tree, work, option)
        if problem is not None:
            # A tree that would never run is not a build result to measure.
            result["host_ok"] = result["cortex_m3_ok"] = False
            details["table_error"] = problem
            return result, details
        try:
            m = cortexm3.measure(tree, manifest, work / "cm3")
        except cortexm3.BuildError as exc:
            result["cortex_m3_ok"] = False
            details["cortex_m3_log"] = exc.log or str(exc)
            return result, details
    result.update({"cortex_m3_ok": True, "text_bytes": m["text_bytes"], "data_bytes": m["data_bytes"],
                   "bss_bytes": m["bss_bytes"],
                   "tick_isr_worst_instructions": m["handler_worst"],
                   "fir_isr_worst_instructions": m["fir_handler_worst"],
                   "tick_isr_total_worst_instructions": m["isr_worst"],
                   "fir_isr_total_worst_instructions": m["fir_isr_worst"]})
    details["measurement"] = m
    return result, details
