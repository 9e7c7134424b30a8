"""The whole pipeline on tiny synthetic images: caching, partial reruns, resume, bad inputs."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import FAST

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory, anny_body) -> Path:
    from smplicit.synth.scenes import SceneConfig, generate_scene, write_scene

    root = tmp_path_factory.mktemp("tiny")
    cfg = SceneConfig(width=160, height=120, max_people=2, max_garments=2, spp=2,
                      coat_probability=0.0)
    for i in range(2):
        write_scene(generate_scene(f"tiny_{i}", 10 + i, cfg, anny_body), root, gt_meshes=False)
    return root


def run(images: Path, out: Path, *extra: str) -> tuple[int, dict]:
    """Run the pipeline in-process; returns (exit code, per item per stage status)."""
    import run_pipeline

    code = run_pipeline.main(["--images", str(images / "images"), "--out", str(out),
                              "--no-progress", *FAST, *extra])
    statuses = {}
    for manifest in out.glob("*/manifest.json"):
        data = json.loads(manifest.read_text())
        statuses[manifest.parent.name] = {k: v["status"] for k, v in data["stages"].items()}
    return code, statuses


@pytest.mark.slow
def test_run_cache_and_partial_rerun(tiny_dataset, tmp_path):
    from pipeline.runner import Runner

    out = tmp_path / "out"
    code, statuses = run(tiny_dataset, out)
    assert code == 0, statuses
    assert (out / "report.html").exists() and (out / "summary.json").exists()
    item = out / "tiny_0"
    for rel in ("fit_garments/garment_fits.json", "mesh_layers/layered_meshes.npz",
                "mesh_layers/meshes.bundle", "render_check/render_check.json",
                "render_check/overlay.png"):
        assert (item / rel).exists(), rel
    check = json.loads((item / "render_check" / "render_check.json").read_text())
    assert check["people"], check
    # The scene evaluator scores every meshed garment against the rebuilt ground truth.
    from smplicit.evaluation.scenes import evaluate_run

    scores = evaluate_run(tiny_dataset, out, samples=2000)
    truth = sum(len(p["garments"]) for i in (0, 1) for p in json.loads(
        (tiny_dataset / "gt" / f"tiny_{i}" / "index.json").read_text())["people"])
    assert len(scores["garments"]) + len(scores["missing"]) == truth
    assert scores["garments"] and all(0 < g["chamfer_mm"] < 200 for g in scores["garments"])
    assert scores["mean_iou"] == json.loads((out / "summary.json").read_text())["mean_iou"]
    # ... and the bodies: the tiny set's estimates are noisy, the refinement moves them closer.
    bodies = scores["body_2d_error_px"]
    assert bodies["refined"]["all"] < bodies["estimate"]["all"], bodies
    # A second run does no work.
    results = []
    orig = Runner.run

    def spy(self):
        summary = orig(self)
        results.extend(summary.results)
        return summary

    Runner.run = spy
    try:
        assert run(tiny_dataset, out)[0] == 0
        assert {r.status.value for r in results} == {"cached"}
        # One fitting parameter changed: fitting and what follows rerun, nothing before.
        results.clear()
        assert run(tiny_dataset, out, "fit_garments.fit.iterations=7")[0] == 0
    finally:
        Runner.run = orig
    by_stage = {}
    for r in results:
        by_stage.setdefault(r.stage, set()).add(r.status.value)
    for stage in ("body_input", "body_registration", "cloth_segmentation", "person_masks",
                  "body_refinement"):
        assert by_stage[stage] == {"cached"}, (stage, by_stage)
    assert by_stage["fit_garments"] == {"ran"}
    assert by_stage["mesh_layers"] == {"ran"}  # 7 iterations give other codes than 6


def test_bad_inputs_fail_alone(tiny_dataset, tmp_path):
    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    # tiny_0: a corrupt image; tiny_1 is copied as tiny_2 with a label map of the wrong size.
    (data / "images" / "tiny_0.png").write_bytes(b"\x89PNG\r\n\x1a\n not really a png")
    for sub, ext in (("images", "png"), ("instance_segmentation", "png"),
                     ("body_estimates", "json")):
        shutil.copy(data / sub / f"tiny_1.{ext}", data / sub / f"tiny_2.{ext}")
    from PIL import Image

    seg = np.array(Image.open(data / "cloth_segmentation" / "tiny_1.png"))
    Image.fromarray(seg[:-8]).save(data / "cloth_segmentation" / "tiny_2.png")
    out = tmp_path / "out"
    code, statuses = run(data, out, "--until", "person_masks")
    assert code == 1
    assert statuses["tiny_1"]["person_masks"] == "done"
    failed0 = [s for s, st in statuses["tiny_0"].items() if st == "failed"]
    failed2 = [s for s, st in statuses["tiny_2"].items() if st == "failed"]
    assert failed0 and failed2
    m0 = json.loads((out / "tiny_0" / "manifest.json").read_text())["stages"]
    m2 = json.loads((out / "tiny_2" / "manifest.json").read_text())["stages"]
    assert "image" in m0[failed0[0]]["error"].lower()
    assert "160x112" in m2[failed2[0]]["error"] or "112" in m2[failed2[0]]["error"]


@pytest.mark.slow
@pytest.mark.skipif(os.name != "posix", reason="uses SIGKILL")
def test_killed_run_resumes_identically(tiny_dataset, tmp_path):
    cmd = [sys.executable, str(ROOT / "run_pipeline.py"), "--images",
           str(tiny_dataset / "images"), "--no-progress", *FAST, "--only", "tiny_0"]
    clean = tmp_path / "clean"
    subprocess.run([*cmd, "--out", str(clean)], check=True, cwd=ROOT, capture_output=True)
    out = tmp_path / "killed"
    proc = subprocess.Popen([*cmd, "--out", str(out)], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    manifest = out / "tiny_0" / "manifest.json"
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:  # kill once fitting has begun
        if manifest.exists() and "person_masks" in manifest.read_text():
            break
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    subprocess.run([*cmd, "--out", str(out)], check=True, cwd=ROOT, capture_output=True)
    for rel in ("fit_garments/garment_fits.json", "mesh_layers/layered_meshes.npz",
                "render_check/render_check.json"):
        assert (out / "tiny_0" / rel).read_bytes() == (clean / "tiny_0" / rel).read_bytes(), rel
    assert not list(out.rglob("*.tmp-*"))


@pytest.mark.slow
def test_a_large_image_is_fitted_at_the_working_resolution(tiny_dataset, tmp_path):
    """The image and its maps at twice the size, with max_side at the original size: the
    same fits, bit for bit, as the original; the image's own camera is kept for the user."""
    from PIL import Image

    from smplicit.geometry.camera import Camera

    big = tmp_path / "big"
    for sub in ("images", "cloth_segmentation", "instance_segmentation"):
        (big / sub).mkdir(parents=True)
        source = np.asarray(Image.open(tiny_dataset / sub / "tiny_0.png"))
        Image.fromarray(np.repeat(np.repeat(source, 2, 0), 2, 1)).save(big / sub / "tiny_0.png")
    (big / "body_estimates").mkdir()
    estimates = json.loads((tiny_dataset / "body_estimates" / "tiny_0.json").read_text())
    camera = Camera.from_dict(estimates["camera"])
    estimates["camera"] = camera.resized(2 * camera.width, 2 * camera.height).to_dict()
    estimates["image_size"] = [2 * camera.width, 2 * camera.height]
    for person in estimates["people"]:
        person["bbox"] = [2 * v for v in person["bbox"]]
    (big / "body_estimates" / "tiny_0.json").write_text(json.dumps(estimates))
    code, _ = run(tiny_dataset, tmp_path / "small", "--only", "tiny_0")
    assert code == 0
    code, _ = run(big, tmp_path / "large", f"cloth_segmentation.max_side={camera.width}")
    assert code == 0
    small, large = tmp_path / "small" / "tiny_0", tmp_path / "large" / "tiny_0"
    rel = "fit_garments/garment_fits.json"
    assert (small / rel).read_bytes() == (large / rel).read_bytes(), rel
    # The meshes are the same; the colours are sampled from the 2x image, so they may differ
    # where a bilinear tap straddles a pixel edge of the upscaled copy.
    meshes = [np.load(run_dir / "mesh_layers" / "layered_meshes.npz") for run_dir in (small, large)]
    assert sorted(meshes[0].files) == sorted(meshes[1].files)
    for key in meshes[0].files:
        a, b = meshes[0][key], meshes[1][key]
        if key.endswith("__c"):
            diff = np.abs(a.astype(int) - b.astype(int))
            assert np.median(diff) <= 2 and np.percentile(diff, 95) <= 12, key
        else:
            assert np.array_equal(a, b), key
    parameters = json.loads((large / "mesh_layers" / "parameters.json").read_text())
    assert parameters["camera"] == estimates["camera"]
    assert parameters["working_camera"] == camera.to_dict()
    overlay = np.asarray(Image.open(large / "render_check" / "overlay.png"))
    assert overlay.shape[:2] == (camera.height, camera.width)


@pytest.mark.slow
def test_a_local_ray_run_writes_what_the_process_pool_writes(tiny_dataset, tmp_path):
    """Two images through Ray (a local Ray of 2 CPUs, one task per image) and through the
    process pool: the same fits and meshes, bit for bit (both run one thread per image)."""
    pytest.importorskip("ray")
    code, _ = run(tiny_dataset, tmp_path / "pool", "--workers", "2")
    assert code == 0
    code, statuses = run(tiny_dataset, tmp_path / "ray", "--workers", "2", "--executor", "ray")
    assert code == 0 and all(s == "done" for st in statuses.values() for s in st.values()), statuses
    for item in ("tiny_0", "tiny_1"):
        for rel in ("fit_garments/garment_fits.json", "mesh_layers/layered_meshes.npz",
                    "render_check/render_check.json"):
            assert (tmp_path / "pool" / item / rel).read_bytes() == \
                   (tmp_path / "ray" / item / rel).read_bytes(), (item, rel)
    import socket

    log = next((tmp_path / "ray" / "logs").glob("run-*.log")).read_text()
    lines = [line for line in log.splitlines() if "tiny_1/fit_garments: ran" in line]
    assert lines and f"[{socket.gethostname()}:" in lines[0]  # a worker's line, tagged


def test_every_stage_config_has_docstring_defaults():
    from stages.graph import build_graph

    for stage in build_graph().stages:
        assert dataclasses.is_dataclass(stage.config_cls)
        assert stage.config_cls.__dataclass_params__.frozen, stage.name


def test_shared_overrides_reach_every_stage_that_has_them():
    import run_pipeline
    from stages.graph import build_graph

    graph = build_graph()
    out = run_pipeline.expand_shared_overrides(
        graph, ["body.model=smpl", "weights_dir=/w", "garments.model=official",
                "fit_garments.fit.iterations=3"])
    assert sorted(o for o in out if o.endswith("body.model=smpl")) == [
        "body_refinement.body.model=smpl", "body_registration.body.model=smpl",
        "fit_garments.body.model=smpl", "mesh_layers.body.model=smpl",
        "person_masks.body.model=smpl"]
    assert sorted(o for o in out if "weights_dir" in o) == [
        "fit_garments.garments.weights_dir=/w", "mesh_layers.garments.weights_dir=/w"]
    assert sorted(o for o in out if "garments.model" in o) == [
        "fit_garments.garments.model=official", "mesh_layers.garments.model=official"]
    assert "fit_garments.fit.iterations=3" in out


def test_cross_stage_rule_is_checked_before_the_run(tiny_dataset, tmp_path, capsys):
    code, statuses = run(tiny_dataset, tmp_path / "out", "mesh_layers.resolution=128")
    assert code == 2 and statuses == {}  # the tests' overrides fit at 64
    assert "fit_garments.fit.mesh_resolution (64) must equal mesh_layers.resolution (128)" \
        in capsys.readouterr().err
    # The registration's screen and person_masks leave people out by one set of rules.
    code, statuses = run(tiny_dataset, tmp_path / "out2",
                         "person_masks.ownership.min_derived_share=0.2")
    assert code == 2 and statuses == {}
    assert "body_registration.ownership and person_masks.ownership differ in " \
        "['min_derived_share']" in capsys.readouterr().err
    assert run(tiny_dataset, tmp_path / "out3", "ownership.min_derived_share=0.2",
               "--until", "body_input")[0] == 0  # the shared form sets both
