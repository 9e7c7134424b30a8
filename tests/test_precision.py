"""The per-machine precision probe: what ``auto`` resolves to, and how its verdict is cached."""

from __future__ import annotations

import json

import pytest
import torch

from smplicit.core import precision
from smplicit.fitting import FitConfig


@pytest.fixture()
def fresh_cache(tmp_path, monkeypatch):
    """An empty per-machine cache folder and no verdict remembered in this process."""
    monkeypatch.setenv("SMPLICIT_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(precision, "_MEMO", {})
    return tmp_path


def test_auto_resolves_to_a_measured_verdict_and_explicit_names_pass_through(fresh_cache):
    probe = precision.probe_precision()
    assert probe.chosen in ("float32", "bfloat16") and probe.source == "probe"
    assert probe.float32_ms > 0 and probe.bfloat16_ms > 0
    # The rule the verdict follows, on the figures it measured.
    assert (probe.chosen == "bfloat16") == (probe.bfloat16_ms
                                            < precision.BFLOAT16_MARGIN * probe.float32_ms)
    assert precision.resolve_dtype("auto") == getattr(torch, probe.chosen)
    assert precision.resolve_dtype("float32") == torch.float32
    assert precision.resolve_dtype("bfloat16") == torch.bfloat16
    with pytest.raises(ValueError, match="float16"):
        precision.resolve_dtype("float16")


def test_the_verdict_is_cached_per_machine_and_per_kernel_cap(fresh_cache, monkeypatch):
    calls = []

    def fake_chain(dtype, repeats, give_up_ms):
        calls.append(dtype)
        return 10.0 if dtype == torch.float32 else 2.0  # bfloat16 5x faster: native

    monkeypatch.setattr(precision, "_time_chain", fake_chain)
    for name in precision.CAP_VARIABLES:  # .ci/run's second pass sets them all
        monkeypatch.delenv(name, raising=False)
    first = precision.probe_precision()
    assert first.chosen == "bfloat16" and len(calls) == 2
    files = list(fresh_cache.glob("precision-*.json"))
    assert len(files) == 1 and json.loads(files[0].read_text())["chosen"] == "bfloat16"

    monkeypatch.setattr(precision, "_MEMO", {})  # a new process: the file answers
    again = precision.probe_precision()
    assert again.source == "cache" and again.chosen == "bfloat16" and len(calls) == 2

    # Capped to AVX2 the kernels differ: the uncapped verdict must not be reused.
    def emulated(dtype, repeats, give_up_ms):
        calls.append(dtype)
        return 10.0 if dtype == torch.float32 else 400.0

    monkeypatch.setattr(precision, "_time_chain", emulated)
    monkeypatch.setenv("ATEN_CPU_CAPABILITY", "avx2")
    capped = precision.probe_precision()
    assert capped.chosen == "float32" and capped.source == "probe" and len(calls) == 4
    assert capped.machine["caps"] == {"ATEN_CPU_CAPABILITY": "avx2"}
    assert len(list(fresh_cache.glob("precision-*.json"))) == 2


def test_a_near_tie_and_a_damaged_cache_file_go_to_float32(fresh_cache, monkeypatch):
    monkeypatch.setattr(precision, "_time_chain",
                        lambda dtype, repeats, give_up_ms: 10.0 if dtype == torch.float32
                        else 9.8)  # 2 % faster: within the margin, the exact precision wins
    assert precision.probe_precision().chosen == "float32"
    (path,) = fresh_cache.glob("precision-*.json")
    path.write_text("{not json")
    monkeypatch.setattr(precision, "_MEMO", {})
    remeasured = precision.probe_precision()
    assert remeasured.source == "probe" and json.loads(path.read_text())["chosen"] == "float32"


def test_configs_refuse_unknown_precisions_and_key_on_the_resolved_one(fresh_cache):
    from stages.mesh_layers import MeshLayersConfig

    with pytest.raises(ValueError, match="search_dtype"):
        FitConfig(search_dtype="half")
    with pytest.raises(ValueError, match="band_dtype"):
        MeshLayersConfig(band_dtype="fp8")
    chosen = precision.probe_precision().chosen
    assert FitConfig().cache_content() == {"search_dtype": chosen, "nearest_dtype": chosen}
    assert FitConfig(nearest_dtype="float32").cache_content()["nearest_dtype"] == "float32"
    assert MeshLayersConfig().cache_content() == {"band_dtype": chosen,
                                                  "projection_grad_dtype": chosen}
