"""Tests of the generic DAG runner (pipeline/) on three toy stages.

    note (item input, text) -> greet -> greeting (json) -> shout -> shout (npz) -> count -> count
                                                                        (debug: preview png)

The stage functions and configs live at module level so that spawned worker processes (and
the subprocess of the kill test) can import them by reference.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest

from pipeline import (
    ArtifactError,
    ConfigError,
    Graph,
    GraphError,
    Item,
    Runner,
    RunOptions,
    Stage,
    StageStatus,
    load_configs,
    read_artifact,
    run_cli,
    write_artifact,
)
from pipeline.artifacts import atomic_write_bytes
from pipeline.cache import Manifest, significant_config, stage_key
from pipeline.config import apply_dict, apply_overrides, build_config, to_dict

RAN, CACHED, FAILED, SKIPPED, MISSING = (StageStatus.RAN, StageStatus.CACHED, StageStatus.FAILED,
                                         StageStatus.SKIPPED, StageStatus.MISSING)


# -- toy stages ------------------------------------------------------------------------------


@dataclass(frozen=True)
class GreetConfig:
    greeting: str = "hello"
    verbose: bool = False  # in the global NOT_SIGNIFICANT set


def greet(inputs, cfg: GreetConfig):
    return {"greeting": {"text": f"{cfg.greeting} {inputs['note'].strip()}"}}


@dataclass(frozen=True)
class ShoutConfig:
    repeat: int = 2
    sleep_s: float = 0.0  # lets the kill test catch the stage mid-run; no effect on output
    NOT_SIGNIFICANT: ClassVar[frozenset[str]] = frozenset({"sleep_s"})


def shout(inputs, cfg: ShoutConfig):
    text = inputs["greeting"]["text"]
    if "boom" in text:
        raise ValueError(f"cannot shout {text!r}")
    time.sleep(cfg.sleep_s)
    codes = np.frombuffer(text.upper().encode(), dtype=np.uint8)
    return {"shout": {"codes": np.tile(codes, cfg.repeat), "repeat": np.array(cfg.repeat)}}


@dataclass(frozen=True)
class CountConfig:
    device: str = "cpu"  # in the global NOT_SIGNIFICANT set


PREVIEWS_MADE: list[int] = []  # one entry per preview count's callable made


def count(inputs, cfg: CountConfig):
    codes = inputs["shout"]["codes"]

    def preview():  # a debug output that costs time is given as a callable
        PREVIEWS_MADE.append(codes.size)
        return np.full((4, max(1, codes.size)), 255, np.uint8)

    return {"count": f"{codes.size} letters\n", "preview": preview}


def toy_graph() -> Graph:
    return Graph([
        Stage("count", "1", ("shout",), {"count": "text"}, CountConfig, count,
              debug_outputs={"preview": "png"}),  # declared out of order on purpose
        Stage("greet", "1", ("note",), {"greeting": "json"}, GreetConfig, greet),
        Stage("shout", "1", ("greeting",), {"shout": "npz"}, ShoutConfig, shout),
    ], item_inputs={"note": "text"})


def make_items(folder: Path, notes: dict[str, str]) -> list[Item]:
    folder.mkdir(parents=True, exist_ok=True)
    items = []
    for name, text in notes.items():
        (folder / f"{name}.txt").write_text(text)
        items.append(Item(name, {"note": folder / f"{name}.txt"}))
    return items


NOTES = {"alice": "alice here", "bob": "bob here"}


def run(out: Path, items, configs=None, **options):
    return Runner(toy_graph(), out, items, configs, RunOptions(**options)).run()


def statuses(summary, item="alice"):
    return {stage: r.status for stage, r in summary.by_item()[item].items()}


def output_files(out: Path) -> dict[str, bytes]:
    """Every artifact under OUT (not logs, manifests or the resolved config), by path."""
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*"))
            if p.is_file() and len(p.relative_to(out).parts) == 3}  # ITEM/STAGE/FILE


@pytest.fixture
def items(tmp_path):
    return make_items(tmp_path / "inputs", NOTES)


# -- caching ---------------------------------------------------------------------------------


def test_first_run_writes_layout_second_run_is_cached(tmp_path, items):
    out = tmp_path / "out"
    first = run(out, items)
    assert first.ok and first.exit_code == 0
    assert statuses(first) == {"greet": RAN, "shout": RAN, "count": RAN}
    assert json.loads((out / "alice/greet/greeting.json").read_text()) == {"text": "hello alice here"}
    assert (out / "bob/count/count.txt").read_text() == "28 letters\n"  # "HELLO BOB HERE" x 2
    assert not (out / "alice/count/debug").exists()
    manifest = json.loads((out / "alice/manifest.json").read_text())
    assert manifest["stages"]["shout"]["status"] == "done"
    assert manifest["stages"]["shout"]["outputs"]["shout"]["file"] == "shout/shout.npz"
    assert (out / "config.resolved.yaml").read_text().count("repeat: 2") == 1
    assert len(list((out / "logs").glob("run-*.log"))) == 1

    second = run(out, items)  # the run index knows both items are finished
    assert {r.status for r in second.results} == {CACHED}
    assert "2 of 2 items finished in earlier runs" in second.log_file.read_text()
    assert "alice/shout" not in second.log_file.read_text()

    note = items[0].inputs["note"]
    os.utime(note, ns=(note.stat().st_atime_ns, note.stat().st_mtime_ns + 10**9))
    third = run(out, items)  # a touched input: back to the worker, whose cache sees the content
    assert {r.status for r in third.results} == {CACHED}
    assert "1 of 2 items finished in earlier runs" in third.log_file.read_text()
    assert "alice/shout: cached" in third.log_file.read_text()


def test_significant_config_change_reruns_stage_and_downstream_only(tmp_path, items):
    out = tmp_path / "out"
    run(out, items)
    summary = run(out, items, {"shout": ShoutConfig(repeat=3)})
    assert statuses(summary) == {"greet": CACHED, "shout": RAN, "count": RAN}
    assert read_artifact(out / "alice/shout/shout.npz", "npz")["repeat"] == 3


def test_not_significant_config_change_reruns_nothing(tmp_path, items):
    out = tmp_path / "out"
    run(out, items)
    configs = {"greet": GreetConfig(verbose=True), "shout": ShoutConfig(sleep_s=0.001),
               "count": CountConfig(device="cuda")}
    assert {r.status for r in run(out, items, configs).results} == {CACHED}


def test_version_bump_and_tampered_output_rerun(tmp_path, items):
    out = tmp_path / "out"
    run(out, items)
    (out / "alice/greet/greeting.json").write_text('{"text": "tampered"}')
    summary = run(out, items)
    # greet reruns and restores identical bytes, so its downstream stays cached.
    assert statuses(summary) == {"greet": RAN, "shout": CACHED, "count": CACHED}
    assert statuses(summary, "bob") == {"greet": CACHED, "shout": CACHED, "count": CACHED}
    graph = toy_graph()
    bumped = Graph([dataclasses.replace(s, version="2") if s.name == "count" else s
                    for s in graph.stages], graph.item_inputs)
    summary = Runner(bumped, out, items).run()
    assert statuses(summary) == {"greet": CACHED, "shout": CACHED, "count": RAN}


def test_failure_is_recorded_other_items_complete_downstream_skipped(tmp_path):
    items = make_items(tmp_path / "inputs", {**NOTES, "carol": "boom"})
    out = tmp_path / "out"
    summary = run(out, items)
    assert not summary.ok and summary.exit_code == 1
    assert summary.failed_items == ("carol",)
    assert statuses(summary, "carol") == {"greet": RAN, "shout": FAILED, "count": SKIPPED}
    assert statuses(summary, "alice") == {"greet": RAN, "shout": RAN, "count": RAN}
    record = json.loads((out / "carol/manifest.json").read_text())["stages"]
    assert record["shout"]["status"] == "failed"
    assert "ValueError: cannot shout 'hello boom'" in record["shout"]["error"]
    assert "Traceback" in record["shout"]["traceback"] and "in shout" in record["shout"]["traceback"]
    assert record["count"] == {**record["count"], "status": "skipped",
                               "error": "upstream stage 'shout' failed"}
    log = summary.log_file.read_text()
    assert "carol/shout: failed" in log and "Traceback" in log
    # A failed stage is retried by the next run (and fails again).
    assert statuses(run(out, items), "carol")["shout"] == FAILED


# -- selection -------------------------------------------------------------------------------


def test_graph_order_and_selection():
    graph = toy_graph()
    assert graph.names == ("greet", "shout", "count")
    assert graph.upstream("count") == ("greet", "shout")
    assert graph.downstream("greet") == ("shout", "count")
    assert graph.select(stage="shout") == ("shout",)
    assert graph.select(from_stage="shout") == ("shout", "count")
    assert graph.select(until="shout") == ("greet", "shout")
    assert graph.select(from_stage="shout", until="shout") == ("shout",)
    with pytest.raises(GraphError, match="unknown stage 'nope'.*greet"):
        graph.select(stage="nope")
    with pytest.raises(GraphError, match="cannot be combined"):
        graph.select(stage="shout", until="count")


def test_stage_option_runs_only_that_stage_on_cached_upstream(tmp_path, items):
    out = tmp_path / "out"
    run(out, items)
    summary = run(out, items, {"shout": ShoutConfig(repeat=3), "greet": GreetConfig()},
                  stage="shout")
    assert statuses(summary) == {"greet": CACHED, "shout": RAN}  # count is not considered
    # Upstream not cached: nothing runs, the run reports it and fails.
    fresh = run(tmp_path / "fresh", items, stage="shout")
    assert statuses(fresh) == {"greet": MISSING, "shout": SKIPPED}
    assert fresh.exit_code == 1
    assert "upstream stage 'greet' not cached" in fresh.by_item()["alice"]["shout"].message
    assert not (tmp_path / "fresh/alice/shout").exists()


def test_from_and_until(tmp_path, items):
    out = tmp_path / "out"
    summary = run(out, items, until="shout")
    assert statuses(summary) == {"greet": RAN, "shout": RAN}
    assert not (out / "alice/count").exists()
    summary = run(out, items, {"shout": ShoutConfig(repeat=4)}, from_stage="shout")
    assert statuses(summary) == {"greet": CACHED, "shout": RAN, "count": RAN}


def test_force_reruns_selected_stages_only(tmp_path, items):
    out = tmp_path / "out"
    run(out, items)
    summary = run(out, items, force=True, stage="greet")
    assert statuses(summary) == {"greet": RAN}
    assert statuses(run(out, items, force=True)) == {"greet": RAN, "shout": RAN, "count": RAN}
    assert {r.status for r in run(out, items).results} == {CACHED}


def test_only_limits_items(tmp_path, items):
    out = tmp_path / "out"
    summary = run(out, items, only=("bob",))
    assert list(summary.by_item()) == ["bob"]
    assert not (out / "alice").exists()
    with pytest.raises(ValueError, match=r"unknown items \['eve'\]"):
        run(out, items, only=("eve",))


def test_debug_outputs_only_with_debug(tmp_path, items):
    out = tmp_path / "out"
    run(out, items)
    summary = run(out, items, debug=True)  # count lacks its debug output: it reruns
    assert statuses(summary) == {"greet": CACHED, "shout": CACHED, "count": RAN}
    preview = read_artifact(out / "alice/count/debug/preview.png", "png")
    assert preview.shape == (4, 32) and preview.dtype == np.uint8
    assert {r.status for r in run(out, items, debug=True).results} == {CACHED}
    assert {r.status for r in run(out, items).results} == {CACHED}


def test_a_debug_output_given_as_a_callable_is_made_only_with_debug(tmp_path, items):
    out = tmp_path / "out"
    PREVIEWS_MADE.clear()
    run(out, items, force=True)
    assert PREVIEWS_MADE == [] and not list(out.rglob("preview.png"))
    run(out, items, debug=True)
    assert sorted(PREVIEWS_MADE) == [28, 32]  # "hello bob here", "hello alice here", twice
    assert len(list(out.rglob("debug/preview.png"))) == 2


def test_missing_item_input_fails_that_item(tmp_path, items):
    items = [*items, Item("dave", {})]
    summary = run(tmp_path / "out", items)
    assert statuses(summary, "dave") == {"greet": FAILED, "shout": SKIPPED, "count": SKIPPED}
    assert "item 'dave' has no input 'note'" in summary.by_item()["dave"]["greet"].message
    assert statuses(summary, "alice")["count"] == RAN


# -- processes and interruption --------------------------------------------------------------


def _matches_one_worker(tmp_path, items, **options):
    """Run ``items`` serially and with ``options``: the same statuses, artifacts and cache
    keys, a failing item kept to itself, and the workers' stage logs in the run's log."""
    serial, other = tmp_path / "serial", tmp_path / "other"
    items = [*items, *make_items(tmp_path / "inputs", {"carol": "boom"})]
    one = run(serial, items, workers=1)
    two = run(other, items, **options)
    assert [(r.item, r.stage, r.status) for r in one.results] == \
           [(r.item, r.stage, r.status) for r in two.results]
    assert output_files(serial) == output_files(other) != {}
    for name in NOTES:
        a, b = (Manifest.load(d / name / "manifest.json", name) for d in (serial, other))
        assert {s: (r.key, r.outputs) for s, r in a.stages.items()} == \
               {s: (r.key, r.outputs) for s, r in b.stages.items()}
    assert "alice/count: ran" in two.log_file.read_text()  # workers log to the run's file


def test_two_workers_match_one_worker(tmp_path, items):
    _matches_one_worker(tmp_path, items, workers=2)


def test_a_local_ray_matches_one_worker(tmp_path, items):
    ray = pytest.importorskip("ray")
    _matches_one_worker(tmp_path, items, workers=2, executor="ray")
    assert not ray.is_initialized()  # the run's own local Ray is stopped after it


def test_ray_tasks_share_the_cores_between_their_threads(monkeypatch):
    pytest.importorskip("ray")
    from pipeline.executors import RayExecutor

    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        monkeypatch.delenv(name, raising=False)
    results = dict(RayExecutor(cpus_per_item=1, workers=2).map_unordered(_thread_caps, [0, 1]))
    assert [caps["OMP_NUM_THREADS"] for caps in results.values()] == ["1", "1"]
    with pytest.raises(ValueError, match="cpus per image must be > 0"):
        RayExecutor(cpus_per_item=0)


def run_for_kill_test(out: str, inputs: str) -> None:
    """Entry point of the subprocess killed by the test below."""
    items = make_items(Path(inputs), NOTES)
    run(Path(out), items, {"shout": ShoutConfig(sleep_s=60)})


def test_killed_run_resumes_to_identical_outputs(tmp_path):
    out, reference = tmp_path / "out", tmp_path / "reference"
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import test_pipeline_runner as t; "
            "t.run_for_kill_test(sys.argv[2], sys.argv[3])")
    proc = subprocess.Popen([sys.executable, "-c", code, str(Path(__file__).parent), str(out),
                             str(tmp_path / "inputs")], cwd=Path(__file__).parents[1])
    manifest = out / "alice/manifest.json"
    try:
        deadline = time.monotonic() + 15
        while '"greet"' not in (manifest.read_text() if manifest.exists() else ""):
            assert proc.poll() is None, "the pipeline subprocess exited early"
            assert time.monotonic() < deadline, "the pipeline subprocess made no progress"
            time.sleep(0.02)
        time.sleep(0.2)  # shout is now sleeping inside run()
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    stages = json.loads(manifest.read_text())["stages"]
    assert list(stages) == ["greet"]  # the interrupted stage left no entry
    assert not (out / "alice/shout/shout.npz").exists()

    items = make_items(tmp_path / "inputs", NOTES)
    resumed = run(out, items)
    assert statuses(resumed) == {"greet": CACHED, "shout": RAN, "count": RAN}
    assert not list(out.rglob("*.tmp-*"))
    run(reference, items)
    assert output_files(out) == output_files(reference)


# -- graph validation ------------------------------------------------------------------------


def test_graph_validation_errors_name_the_culprit():
    a = Stage("a", "1", ("note",), {"x": "json"}, GreetConfig, greet)
    with pytest.raises(GraphError, match="'x' is produced by both stage 'a' and stage 'b'"):
        Graph([a, Stage("b", "1", (), {"x": "json"}, GreetConfig, greet)], {"note": "text"})
    with pytest.raises(GraphError, match="stage 'b' needs input 'y', which no stage produces"):
        Graph([a, Stage("b", "1", ("y",), {"z": "json"}, GreetConfig, greet)], {"note": "text"})
    with pytest.raises(GraphError, match="cycle: (b -> c -> b|c -> b -> c)"):
        Graph([a, Stage("b", "1", ("x", "w"), {"v": "json"}, GreetConfig, greet),
               Stage("c", "1", ("v",), {"w": "json"}, GreetConfig, greet)], {"note": "text"})
    with pytest.raises(GraphError, match="two stages are called 'a'"):
        Graph([a, a], {"note": "text"})
    with pytest.raises(GraphError, match="debug output of stage 'count'"):
        Graph([*toy_graph().stages, Stage("d", "1", ("preview",), {"q": "json"}, GreetConfig,
                                          greet)], {"note": "text"})
    with pytest.raises(GraphError, match="unknown artifact kind 'pickle'"):
        Stage("e", "1", (), {"x": "pickle"}, GreetConfig, greet)
    with pytest.raises(GraphError, match="frozen dataclass"):
        Stage("e", "1", (), {"x": "json"}, dict, greet)
    with pytest.raises(GraphError, match="trailing comma"):
        Stage("e", "1", "note", {"x": "json"}, GreetConfig, greet)


def test_stage_must_return_its_declared_outputs(tmp_path, items):
    bad = Stage("greet", "1", ("note",), {"greeting": "json"}, GreetConfig,
                lambda inputs, cfg: {"greting": {}})
    summary = Runner(Graph([bad], {"note": "text"}), tmp_path / "out", items).run()
    message = summary.by_item()["alice"]["greet"].message
    assert "missing outputs ['greeting'], undeclared outputs ['greting']" in message


# -- artifacts and config --------------------------------------------------------------------


def test_atomic_write_leaves_no_tmp_file(tmp_path, monkeypatch):
    path = tmp_path / "a" / "x.json"
    write_artifact(path, "json", {"b": 1, "a": [1, 2]})
    assert [p.name for p in path.parent.iterdir()] == ["x.json"]

    def broken_fsync(fd):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_bytes(tmp_path / "a" / "y.bin", b"data")
    assert [p.name for p in path.parent.iterdir()] == ["x.json"]


def test_codecs_round_trip_deterministically(tmp_path):
    rng = np.random.default_rng(0)
    arrays = {"f": rng.normal(size=(3, 2)).astype(np.float32), "i": np.arange(5)}
    cases = {
        "json": ({"a": np.float32(1.5), "b": [1, "x"]}, {"a": 1.5, "b": [1, "x"]}),
        "text": ("héllo\n", "héllo\n"),
        "bytes": (b"\x00\x01", b"\x00\x01"),
        "glb": (b"glTF", b"glTF"),
        "mesh_obj": ("v 0 0 0\n", b"v 0 0 0\n"),
    }
    for kind, (obj, expected) in cases.items():
        write_artifact(tmp_path / kind, kind, obj)
        assert read_artifact(tmp_path / kind, kind) == expected
    for kind, image in {"png": rng.integers(0, 255, (4, 5, 3), dtype=np.uint8),
                        "png16": rng.integers(0, 65535, (4, 5), dtype=np.uint16)}.items():
        write_artifact(tmp_path / kind, "png", image)
        back = read_artifact(tmp_path / kind, "png")
        assert back.dtype == image.dtype and np.array_equal(back, image)
    first = write_artifact(tmp_path / "a.npz", "npz", arrays)
    time.sleep(0.01)
    assert write_artifact(tmp_path / "b.npz", "npz", dict(reversed(arrays.items()))) == first
    back = read_artifact(tmp_path / "a.npz", "npz")
    assert all(np.array_equal(back[k], v) and back[k].dtype == v.dtype for k, v in arrays.items())
    with pytest.raises(TypeError, match=r"png artifact expects .* got float64 \(2, 2\)"):
        write_artifact(tmp_path / "bad.png", "png", np.zeros((2, 2)))


def test_corrupt_or_missing_artifact_error_names_the_path(tmp_path):
    (tmp_path / "broken.npz").write_bytes(b"not a zip")
    with pytest.raises(ArtifactError, match="broken.npz"):
        read_artifact(tmp_path / "broken.npz", "npz")
    with pytest.raises(ArtifactError, match=r"json artifact .*nothing.json is missing"):
        read_artifact(tmp_path / "nothing.json", "json")


def test_config_yaml_and_overrides(tmp_path):
    graph = toy_graph()
    yaml_file = tmp_path / "cfg.yaml"
    yaml_file.write_text("shout:\n  repeat: 5\ngreet:\n  greeting: hi\n")
    configs = load_configs(graph, yaml_file, ["shout.sleep_s=2", "greet.greeting=007",
                                              "greet.verbose=true"])
    assert configs["shout"] == ShoutConfig(repeat=5, sleep_s=2.0)
    assert configs["greet"] == GreetConfig(greeting="007", verbose=True)
    assert configs["count"] == CountConfig()
    with pytest.raises(ConfigError, match="unknown config key 'shout.repeats'; allowed keys: "
                                          "repeat, sleep_s"):
        load_configs(graph, None, ["shout.repeats=3"])
    with pytest.raises(ConfigError, match="shout.repeat: expected an int, got 'many'"):
        load_configs(graph, None, ["shout.repeat=many"])
    yaml_file.write_text("shuot:\n  repeat: 5\n")
    with pytest.raises(ConfigError, match="unknown stage 'shuot'.*greet, shout, count"):
        load_configs(graph, yaml_file)


def test_cli_exit_codes(tmp_path, capsys):
    make_items(tmp_path / "inputs", {**NOTES, "carol": "boom"})

    def discover(folder: Path) -> list[Item]:
        return [Item(p.stem, {"note": p}) for p in sorted(folder.glob("*.txt"))]

    args = [str(tmp_path / "inputs"), "--out", str(tmp_path / "out"), "--no-progress"]
    assert run_cli(toy_graph(), discover, [*args, "--only", "alice,bob", "shout.repeat=3"]) == 0
    assert read_artifact(tmp_path / "out/bob/shout/shout.npz", "npz")["repeat"] == 3
    assert run_cli(toy_graph(), discover, args) == 1
    assert "carol/shout: failed" in capsys.readouterr().out
    assert run_cli(toy_graph(), discover, [*args, "shout.nope=1"]) == 2


@dataclass(frozen=True)
class OptimConfig:
    lr: float = 0.01
    device: str = "cpu"


@dataclass(frozen=True)
class FitConfig:
    iterations: int = 10
    size: tuple[int, int] = (2, 3)
    weights: tuple[float, ...] = (1.0,)
    init: str | None = None
    optim: OptimConfig = field(default_factory=OptimConfig)


def test_nested_config_coercion_and_significant_fields():
    cfg = apply_overrides(FitConfig(), ["optim.lr=1", "size=[4, 5]", "weights=[1, 2.5]",
                                        "init=null", "iterations=50"])
    assert cfg == FitConfig(50, (4, 5), (1.0, 2.5), None, OptimConfig(lr=1.0))
    assert isinstance(cfg.optim.lr, float)
    assert apply_dict(cfg, {"optim": {"device": "cuda"}}).optim == OptimConfig(1.0, "cuda")
    assert build_config(FitConfig, {"init": "mean"}, ["init=007"]).init == "007"
    assert to_dict(cfg)["size"] == [4, 5]
    with pytest.raises(ConfigError, match="'optim' is a config section; set one of its fields: "
                                          "lr, device"):
        apply_overrides(cfg, ["optim=3"])
    with pytest.raises(ConfigError, match="size: expected 2 values, got 3"):
        apply_dict(cfg, {"size": [1, 2, 3]})

    stage = Stage("fit", "1", ("note",), {"fit": "json"}, FitConfig, greet)
    on_gpu = dataclasses.replace(cfg, optim=OptimConfig(lr=1.0, device="cuda"))
    assert significant_config(stage, on_gpu) == significant_config(stage, cfg)
    assert "device" not in significant_config(stage, cfg)["optim"]
    only_iterations = dataclasses.replace(stage, significant=("iterations",))
    hashes = {"note": "0" * 64}
    assert stage_key(only_iterations, cfg, hashes) == \
           stage_key(only_iterations, dataclasses.replace(cfg, size=(9, 9)), hashes)
    assert stage_key(stage, cfg, hashes) != \
           stage_key(stage, dataclasses.replace(cfg, size=(9, 9)), hashes)
    assert stage_key(stage, cfg, hashes) != stage_key(stage, cfg, {"note": "1" * 64})


def test_replacing_garment_weights_in_place_reruns_fitting_and_meshing(tmp_path):
    """fit_garments' and mesh_layers' keys hold the content of the weights they load."""
    from pipeline.cache import stage_key
    from smplicit.core.model import GarmentModelConfig
    from stages.fit_garments import STAGE as FIT
    from stages.fit_garments import FitGarmentsConfig
    from stages.mesh_layers import STAGE as MESH
    from stages.mesh_layers import MeshLayersConfig

    (tmp_path / "upper.pt").write_bytes(b"first weights")
    garments = GarmentModelConfig(weights_dir=str(tmp_path))
    for stage, cfg in ((FIT, FitGarmentsConfig(garments=garments)),
                       (MESH, MeshLayersConfig(garments=garments))):
        hashes = {name: "h" for name in stage.inputs}
        before = stage_key(stage, cfg, hashes)
        assert stage_key(stage, cfg, hashes) == before
        (tmp_path / "upper.pt").write_bytes(b"retrained weights")
        assert stage_key(stage, cfg, hashes) != before, stage.name
        (tmp_path / "upper.pt").write_bytes(b"first weights")


def _thread_caps(_job) -> dict:
    import os

    from pipeline.executors import THREAD_VARIABLES

    return {name: os.environ.get(name) for name in THREAD_VARIABLES}


def test_worker_processes_share_the_cores_between_their_threads(monkeypatch):
    """Two workers on two cores get one thread each; a user's own setting is kept."""
    from pipeline.executors import ProcessExecutor, threads_per_worker

    assert threads_per_worker(2, cores=2) == 1 and threads_per_worker(3, cores=2) == 1
    assert threads_per_worker(2, cores=16) == 8 and threads_per_worker(1, cores=4) == 4
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")  # the user's choice wins
    expected = str(threads_per_worker(2))
    results = dict(ProcessExecutor(2).map_unordered(_thread_caps, [0, 1]))
    assert len(results) == 2
    for caps in results.values():
        assert caps == {"OMP_NUM_THREADS": expected, "MKL_NUM_THREADS": "3",
                        "OPENBLAS_NUM_THREADS": expected}, caps
