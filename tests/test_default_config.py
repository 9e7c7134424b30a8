"""configs/default.yaml is what ``python -m stages.defaults --write`` makes of the dataclasses."""

from __future__ import annotations

import dataclasses

import pytest
import yaml

from pipeline.config import load_configs, to_dict
from pipeline.defaults import field_docs, one_line, yaml_scalar
from stages.defaults import DEFAULT_YAML, DEFAULT_YAML_NAME, REGENERATE, default_yaml_text
from stages.graph import build_graph


def test_committed_file_is_current():
    assert DEFAULT_YAML.read_bytes() == default_yaml_text().encode("utf-8"), (
        f"{DEFAULT_YAML_NAME} differs from the config dataclasses: run  {REGENERATE}")


def test_file_loads_to_the_defaults():
    graph = build_graph()
    written = yaml.safe_load(DEFAULT_YAML.read_text(encoding="utf-8"))
    assert list(written) == list(graph.names)
    for stage in graph.stages:
        assert written[stage.name] == to_dict(stage.config_cls()), stage.name
    configs = load_configs(graph, DEFAULT_YAML)  # what --config configs/default.yaml parses to
    assert configs == {stage.name: stage.config_cls() for stage in graph.stages}


def test_lines_fit_and_fields_are_commented():
    lines = DEFAULT_YAML.read_text(encoding="utf-8").splitlines()
    assert max(len(line) for line in lines) <= 100
    assert any(line.startswith("  min_score: 0.3") and "# People whose" in line
               for line in lines)


@pytest.mark.parametrize("value", ["", "yes", "no", "on", "null", "~", "true", "123", "1e3",
                                   "0x1f", "1.5", "a: b", "#x", "- a", "[a]", "{a: 1}", " a",
                                   "a,b", "cihp", "configs/labels/atr.yaml", "007", "2024-01-01"])
def test_strings_read_back_as_strings(value):
    text = yaml_scalar(value)
    assert yaml.safe_load(f"k: {text}") == {"k": value}
    assert yaml.safe_load(f"k: [{text}, {{x: {text}}}]") == {"k": [value, {"x": value}]}


@pytest.mark.parametrize("value", [None, True, False, 0, -3, 0.0, 3e-4, 1e-05, 2000.0, 1e20,
                                   float("inf")])
def test_scalars_read_back(value):
    assert yaml.safe_load(f"k: {yaml_scalar(value)}") == {"k": value}


def test_one_line_takes_the_first_sentence_and_fits():
    assert one_line("Fit codes (paper Eq. 2). More here.", 60) == "Fit codes (paper Eq. 2)"
    assert one_line("Uses ``auto``, e.g. this. Then", 60) == "Uses auto, e.g. this"
    assert one_line("First line\n    goes on.\n\n    Second paragraph.", 60) == \
        "First line goes on"
    long = "Weight of a term that is long enough: it does not fit in the room it has at all"
    assert one_line(long, 50) == "Weight of a term that is long enough"
    cut = one_line("word " * 30, 40)
    assert len(cut) <= 40 and cut.endswith("...")


def test_field_docs_reads_the_string_under_each_field():
    @dataclasses.dataclass(frozen=True)
    class Base:
        a: int = 1
        """The a."""

    @dataclasses.dataclass(frozen=True)
    class Derived(Base):
        b: int = 2
        c: int = 3
        """The c."""

    assert field_docs(Derived) == {"a": "The a.", "c": "The c."}
