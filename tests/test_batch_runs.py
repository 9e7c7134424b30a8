"""Batch runs on toy stages: shards, the run index, dead workers, a killed driver, progress.

    note (item input) -> tally (json): a stage that can sleep, record that it completed, and
    kill its own worker process once.

Stage functions live at module level so that spawned and Ray workers import them by name.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import pytest

from pipeline import Graph, Item, Runner, RunOptions, Stage, StageStatus
from pipeline.index import IndexEntry, RunIndex, parse_shard, shard_of
from pipeline.progress import Progress


@dataclass(frozen=True)
class TallyConfig:
    sleep_s: float = 0.0
    log_dir: str = ""  # each completed run appends "<note> <parent pid>" to log_dir/completed.txt
    kill_once: str = ""  # note whose first run SIGKILLs its own worker process
    NOT_SIGNIFICANT: ClassVar[frozenset[str]] = frozenset({"sleep_s", "log_dir", "kill_once"})


def tally(inputs, cfg: TallyConfig):
    note = inputs["note"].strip()
    if cfg.kill_once == note:
        marker = Path(cfg.log_dir) / f"killed-{note}"
        if not marker.exists():
            marker.write_text("")
            os.kill(os.getpid(), signal.SIGKILL)  # as the OOM killer would
    time.sleep(cfg.sleep_s)
    if cfg.log_dir:
        with open(Path(cfg.log_dir) / "completed.txt", "a") as f:
            f.write(f"{note} {os.getppid()}\n")  # a Ray worker's parent: its node's raylet
    return {"tally": {"note": note, "letters": len(note)}}


def tally_graph() -> Graph:
    return Graph([Stage("tally", "1", ("note",), {"tally": "json"}, TallyConfig, tally)],
                 item_inputs={"note": "text"})


def make_items(folder: Path, count: int) -> list[Item]:
    folder.mkdir(parents=True, exist_ok=True)
    items = []
    for k in range(count):
        name = f"img_{k:03d}"
        if not (folder / f"{name}.txt").exists():  # a rewrite would count as a new input
            (folder / f"{name}.txt").write_text(name)
        items.append(Item(name, {"note": folder / f"{name}.txt"}))
    return items


def run(out: Path, items, cfg: TallyConfig | None = None, **options):
    return Runner(tally_graph(), out, items, {"tally": cfg or TallyConfig()},
                  RunOptions(progress=False, **options)).run()


def completed(log_dir: Path) -> list[str]:
    path = log_dir / "completed.txt"
    return [line.split()[0] for line in path.read_text().splitlines()] if path.exists() else []


def index_lines(out: Path) -> list[dict]:
    return [json.loads(line) for path in sorted((out / "index").glob("*.jsonl"))
            for line in path.read_text().splitlines()]


# -- shards and the index ----------------------------------------------------------------------


def test_two_shards_cover_every_item_exactly_once(tmp_path):
    items = make_items(tmp_path / "inputs", 12)
    out = tmp_path / "out"
    first = run(out, items, shard=(0, 2))
    second = run(out, items, shard=(1, 2))
    names = [r.item for r in first.results] + [r.item for r in second.results]
    assert sorted(names) == [i.name for i in items]  # each once, none missing
    assert first.results and second.results  # 12 names do not all hash to one shard
    assert {p.name for p in (out / "index").iterdir()} == {"shard-0-of-2.jsonl",
                                                          "shard-1-of-2.jsonl"}
    assert sorted(e["item"] for e in index_lines(out)) == [i.name for i in items]
    # The split is by name alone: the same items, listed in another order or with others
    # beside them, land in the same shard.
    assert all(shard_of(i.name, 2) == 0 for i in items if i.name in
               {r.item for r in first.results})
    more = make_items(tmp_path / "more", 20)
    again = Runner(tally_graph(), tmp_path / "other", list(reversed(more)), None,
                   RunOptions(progress=False, shard=(0, 2)))
    assert {i.name for i in again.items} >= {r.item for r in first.results}
    # A plain run afterwards finds every item finished by one shard or the other.
    assert {r.status for r in run(out, items).results} == {StageStatus.CACHED}


def test_shard_argument_is_checked():
    assert parse_shard("3/4") == (3, 4)
    for bad in ("4/4", "-1/2", "1", "a/b", "0/0"):
        with pytest.raises(ValueError, match="shard"):
            parse_shard(bad)


def test_index_skips_a_torn_line_and_the_latest_entry_wins(tmp_path):
    index = RunIndex(tmp_path)
    index.append(IndexEntry("a", "f1", complete=False))
    index.append(IndexEntry("a", "f1", complete=True, files={"manifest.json": [1, 2]}))
    index.close()
    with open(index.path, "a") as f:
        f.write('{"item": "b", "fingerp')  # a kill mid-write
    again = RunIndex(tmp_path).load()
    assert set(again.entries) == {"a"} and again.entries["a"].complete
    again.append(IndexEntry("b", "f2", complete=True))  # starts on a line of its own
    again.close()
    assert set(RunIndex(tmp_path).load().entries) == {"a", "b"}


def test_index_compacts_a_log_of_many_reruns(tmp_path):
    index = RunIndex(tmp_path)
    for k in range(10):
        index.append(IndexEntry("a", f"f{k}", complete=True))
    index.append(IndexEntry("b", "g", complete=True))
    index.compact()
    index.close()
    assert len(index.path.read_text().splitlines()) == 2
    loaded = RunIndex(tmp_path).load()
    assert loaded.entries["a"].fingerprint == "f9" and loaded.entries["b"].fingerprint == "g"


def test_a_changed_output_sends_the_item_back_to_its_worker(tmp_path):
    items = make_items(tmp_path / "inputs", 2)
    logs = tmp_path / "logs"
    logs.mkdir()
    out = tmp_path / "out"
    run(out, items, TallyConfig(log_dir=str(logs)))
    (out / "img_000/tally/tally.json").write_text('{"note": "tampered"}')
    summary = run(out, items, TallyConfig(log_dir=str(logs)))
    assert summary.status("img_000", "tally") == StageStatus.RAN
    assert summary.status("img_001", "tally") == StageStatus.CACHED
    assert completed(logs) == ["img_000", "img_001", "img_000"]
    assert json.loads((out / "img_000/tally/tally.json").read_text())["note"] == "img_000"


# -- dead workers, a dead driver ---------------------------------------------------------------


@pytest.mark.parametrize("executor", ["local", "ray"])
def test_a_worker_killed_mid_item_is_retried(tmp_path, executor):
    if executor == "ray":
        pytest.importorskip("ray")
    items = make_items(tmp_path / "inputs", 4)
    logs = tmp_path / "logs"
    logs.mkdir()
    cfg = TallyConfig(log_dir=str(logs), kill_once="img_001", sleep_s=0.2)
    summary = run(tmp_path / "out", items, cfg, workers=2, executor=executor)
    assert summary.ok, summary.table()
    assert (logs / "killed-img_001").exists()  # the first attempt did die
    assert sorted(completed(logs)) == [i.name for i in items]  # each completed once
    assert sorted(e["item"] for e in index_lines(tmp_path / "out")) == [i.name for i in items]


def driver_for_kill_test(out: str, inputs: str, logs: str) -> None:
    """Entry point of the driver subprocess that the test below kills."""
    items = make_items(Path(inputs), 8)
    run(Path(out), items, TallyConfig(sleep_s=0.6, log_dir=logs), workers=2)


@pytest.mark.parametrize("executor", ["local", pytest.param("ray", marks=pytest.mark.slow)])
def test_a_killed_driver_resumes_with_no_item_lost_or_redone(tmp_path, executor):
    if executor == "ray":
        pytest.importorskip("ray")
    out, inputs, logs = tmp_path / "out", tmp_path / "inputs", tmp_path / "logs"
    logs.mkdir()
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import test_batch_runs as t; "
            "t.driver_for_kill_test(*sys.argv[2:])")
    if executor == "ray":
        code = code.replace("t.driver_for_kill_test(*sys.argv[2:])",
                            "t.run_with_ray(*sys.argv[2:])")
    proc = subprocess.Popen([sys.executable, "-c", code, str(Path(__file__).parent), str(out),
                             str(inputs), str(logs)], cwd=Path(__file__).parents[1])
    try:
        deadline = time.monotonic() + 90
        while len(index_lines(out)) < 3 if (out / "index").exists() else True:
            assert proc.poll() is None, "the driver exited early"
            assert time.monotonic() < deadline, "the driver made no progress"
            time.sleep(0.05)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    before = {e["item"] for e in index_lines(out)}
    assert 3 <= len(before) < 8
    items = make_items(inputs, 8)
    resumed = Runner(tally_graph(), out, items, {"tally": TallyConfig(log_dir=str(logs))},
                     RunOptions(progress=False, workers=2, executor=executor)).run()
    assert resumed.ok
    log = resumed.log_file.read_text()
    assert f"{len(before)} of 8 items finished in earlier runs" in log
    for name in before:  # not sent to a worker again
        assert f"{name}/tally: " not in log
    lines = index_lines(out)
    assert sorted(e["item"] for e in lines) == [i.name for i in items]  # none twice or lost
    assert all(e["complete"] for e in lines)
    # Items finished before the kill were computed once; an item in flight may have been
    # completed by an orphaned worker, and is then found in the cache, never redone.
    assert sorted(set(completed(logs))) == [i.name for i in items]
    assert len(completed(logs)) == 8, completed(logs)


def run_with_ray(out: str, inputs: str, logs: str) -> None:
    items = make_items(Path(inputs), 8)
    run(Path(out), items, TallyConfig(sleep_s=0.6, log_dir=logs), workers=2, executor="ray")


# -- progress --------------------------------------------------------------------------------


def test_progress_counts_only_the_items_that_did_work_in_its_rate():
    progress = Progress(total=10)
    for _ in range(4):
        progress.update(worked=False, ok=True)
    assert progress.per_minute() is None and "4 finished earlier" in progress.line()
    progress._t0 -= 60.0  # a minute ago
    progress.update(worked=True, ok=True)
    progress.update(worked=True, ok=False)
    rate = progress.per_minute()
    assert 1.9 < rate <= 2.0  # 2 items in a minute, not 6
    assert 115 < progress.eta_seconds() <= 121  # 4 left at 2 a minute
    line = progress.line()
    assert line.startswith("6/10 images (1 failed, 4 finished earlier)") and "ETA" in line


def test_progress_lines_reach_the_run_log(tmp_path):
    summary = run(tmp_path / "out", make_items(tmp_path / "inputs", 3))
    log = summary.log_file.read_text()
    assert "img_002: done; 3/3 images" in log or "3/3 images" in log
    assert "images/min" in log


# -- a Ray cluster of two nodes ----------------------------------------------------------------


@pytest.mark.slow
def test_a_two_node_ray_cluster_runs_every_item_once(tmp_path, monkeypatch):
    """Two raylets on this machine stand in for two machines: the run joins the cluster by
    address, as on a real one, and its items spread over both nodes."""
    pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    # The nodes' workers import the stages as a cluster's would: from their own environment.
    here = str(Path(__file__).parent)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [
        here, str(Path(here).parent), os.environ.get("PYTHONPATH")])))

    items = make_items(tmp_path / "inputs", 6)
    serial = run(tmp_path / "serial", items)
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        logs = tmp_path / "logs"
        logs.mkdir()
        summary = run(tmp_path / "ray", items, TallyConfig(sleep_s=0.5, log_dir=str(logs)),
                      workers=2, executor="ray", ray_address=cluster.address)
    finally:
        cluster.shutdown()
    assert [(r.item, r.status) for r in summary.results] == \
           [(r.item, r.status) for r in serial.results]
    for item in items:
        a, b = (d / item.name / "tally/tally.json" for d in (tmp_path / "serial", tmp_path / "ray"))
        assert a.read_bytes() == b.read_bytes()
    raylets = {line.split()[1] for line in (logs / "completed.txt").read_text().splitlines()}
    assert len(raylets) == 2, raylets  # the workers of both nodes took items
