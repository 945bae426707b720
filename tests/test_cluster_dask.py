"""``--executor dask://HOST:PORT``: the same study on a dask.distributed cluster gives the same
bits as the local pool. The cluster is a LocalCluster on loopback that this module starts (one
in-process worker, two threads), reached through its TCP address like a remote scheduler."""

from __future__ import annotations

import contextlib
import io
import json
import socket

import pytest
from distributed import LocalCluster

from shapegen.cli import main
from shapegen.executors import parse_executor
from shapegen.shaping.shapers import um_zv


@pytest.fixture(scope="module")
def dask_address():
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp",
                      host="127.0.0.1", dashboard_address=None) as cluster:
        yield "dask://" + cluster.scheduler_address.split("://", 1)[1]


@pytest.fixture(scope="module")
def shaper_csv(tmp_path_factory):
    t, a = um_zv(0.5, 0.0)
    p = tmp_path_factory.mktemp("shaper") / "um_zv.csv"
    p.write_text("amplitude,time_s\n" + "".join(f"{int(x)},{y:.6f}\n" for x, y in zip(a, t)))
    return str(p)


def run(*args):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(list(args))
    return rc, out.getvalue(), err.getvalue()


def same_on_both(*args, address):
    rc_local, local, err = run(*args)
    assert rc_local == 0, err
    rc_dask, remote, err = run(*args, "--executor", address)
    assert rc_dask == 0, err
    assert remote == local                       # the whole JSON document, byte for byte
    return json.loads(local)


def test_simulate_grid(dask_address, shaper_csv):
    doc = same_on_both("simulate", shaper_csv, "--length", "12,20", "--offset", "1.5,3",
                       "--hold", "4", "--json", address=dask_address)
    assert len(doc["rows"]) == 4 and all(r["shaped_pp_m"] > 0 for r in doc["rows"])


def test_multibody_sweep(dask_address):
    doc = same_on_both("sweep", "--method", "multibody", "--length", "10", "--offset", "2",
                       "--json", address=dask_address)
    assert 0.1 < doc["rows"][0]["f1_hz"] < doc["rows"][0]["f2_hz"] < 1.0


def test_emulate_monte_carlo(dask_address, shaper_csv):
    doc = same_on_both("emulate", shaper_csv, "--target", "s7-200", "--hold", "3", "--runs", "4",
                       "--seed", "2", "--scan-ms", "2:6", "--json", address=dask_address)
    assert doc["monte_carlo"]["runs"] == 4


@pytest.mark.parametrize("spec", ["dask://", "dask://host", "tcp://127.0.0.1:8786",
                                  "dask://127.0.0.1:99999", "cluster"])
def test_a_malformed_executor_is_exit_2_naming_the_option(spec, shaper_csv):
    rc, out, err = run("simulate", shaper_csv, "--length", "12", "--offset", "1.5",
                       "--executor", spec)
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and "--executor" in err and "Traceback" not in err


def test_an_unreachable_scheduler_is_exit_2_not_a_hang(shaper_csv, monkeypatch):
    from shapegen import executors
    monkeypatch.setattr(executors, "CONNECT_TIMEOUT_S", 0.5)   # nobody answers: any timeout gives up
    with socket.socket() as s:                    # a loopback port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc, out, err = run("simulate", shaper_csv, "--length", "12", "--offset", "1.5",
                       "--executor", f"dask://127.0.0.1:{port}")
    assert rc == 2 and out == ""
    assert "--executor: cannot reach the dask scheduler" in err and err.count("\n") == 1


def test_local_means_no_cluster():
    assert parse_executor(None) is None and parse_executor("local") is None
    assert parse_executor("dask://127.0.0.2:8786") == ("dask", "tcp://127.0.0.2:8786")


@pytest.mark.parametrize("target", [("--target", "psoc5lp"),
                                    ("--target", "s7-200", "--s7-timing", "interrupt", "--scan-ms", "0.5:1.5")],
                         ids=["psoc5lp", "s7-200"])
def test_schedule_monte_carlo_over_the_envelope(dask_address, tmp_path_factory, hoist_schedule, target):
    from shapegen.fileio import write_json_atomic
    p = tmp_path_factory.mktemp("schedule") / "schedule.json"
    write_json_atomic(p, hoist_schedule(2))
    # 4 runs: 4 chunks over the cluster's two threads and the local pool, as many as make the
    # bit-for-bit comparison (each chunk's results depend on the seed and its run indices only)
    out = same_on_both("emulate", "--schedule", str(p), *target, "--plant", "crane", "--length", "20",
                       "--runs", "4", "--seed", "4", "--json", address=dask_address)
    smc = out["schedule_monte_carlo"]
    assert smc["runs"] == 4 and len(smc["draws"]) == 4
    assert {d["segment"] for d in smc["draws"]} <= {1, 2}
