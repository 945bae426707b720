"""The last step: the list of files, the summary at the top of the report, then results.json and
report.html (the summary is written last because it quotes every other step)."""

from __future__ import annotations

from shapegen.fileio import write_json_atomic
from shapegen.pipeline.context import Run
from shapegen.pipeline.summary import summary_lines

# The summary's first word of each step line is the step's short name; the report's bullet
# says "Step N, ..." instead.
_SHORT_NAMES = {"1": "modes", "2": "commands", "3": "maneuvers", "4": "firmware", "5": "emulation"}


def run(run: Run) -> None:
    doc = run.results.doc
    s = run.report.section("Files written")
    files = sorted(set(doc["files"]) | {"results.json", "report.html"})
    doc["files"] = files
    s.paragraph("Next to this report in " + (run.out_name or run.out.name) + "/: " + ", ".join(files) + ".")

    summary = run.report.insert_section(0, "Summary")
    summary.paragraph("What each step found (details, tables and figures below). A step marked "
                      "unavailable or failed was not computed; no number stands in for it.")
    bullets = []
    for line in summary_lines(doc, run.out)[1:-1]:
        step, _, rest = line.partition(" ")
        words = rest.split()
        bullets.append(f"Step {step}, {' '.join(words[1:]) if words[0] == _SHORT_NAMES.get(step) else rest}")
    run.report.bullets(summary, bullets)
    write_json_atomic(run.path("results.json"), run.results.to_json())
    run.report.write(run.path("report.html"))
