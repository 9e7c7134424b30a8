"""Stage specs and the DAG they form.

A ``Stage`` says what it needs (artifact names), what it makes (artifact name -> kind), which
frozen dataclass configures it, and a ``run(inputs, cfg) -> outputs`` function that never
touches paths. ``Graph`` checks a list of stages before anything runs, as kedro does: unique
stage and output names, every input produced by exactly one stage or provided by item
discovery, no cycles. It then answers order and selection questions for the runner.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from .artifacts import get_kind

__all__ = ["Graph", "GraphError", "Stage"]

# Stage and artifact names become folder and file names, and stage names head dotted config
# overrides (``fit.iterations=5``): so no dots, slashes or spaces.
_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_-]*$")
_DOTTED_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")  # item names: file stems


class GraphError(ValueError):
    """The stage list does not form a valid pipeline; the message names the stage/artifact."""


def check_name(what: str, name: Any, dots: bool = False) -> None:
    """GraphError unless ``name`` is safe as a file/folder name (and, unless ``dots``, dot-free)."""
    pattern = _DOTTED_NAME_RE if dots else _NAME_RE
    if not isinstance(name, str) or not pattern.match(name):
        allowed = "letters, digits, '_', '-'" + (" and '.'" if dots else "")
        raise GraphError(f"{what} {name!r} is not a valid name: use {allowed}, not starting "
                         "with '-' or '.' (it becomes a file or folder name)")


@dataclass(frozen=True)
class Stage:
    """One step of the pipeline.

    Attributes:
        name: unique stage name; also the folder of its artifacts and its config section.
        version: bump it when the code changes what the stage computes; it is part of the
            cache key, so a bump reruns this stage (and whatever its new outputs change).
        inputs: artifact names it reads: outputs of other stages or item inputs.
        outputs: artifact name -> kind (see ``pipeline.artifacts``).
        config_cls: a frozen dataclass type; ``config_cls()`` must give the defaults.
        run: ``run(inputs, cfg) -> outputs``; ``inputs`` maps each input name to its loaded
            object, the result maps each output name to an object of its kind.
        debug_outputs: extra outputs (name -> kind) written only with ``--debug``; ``run``
            may return them or not. One that costs time to make may be returned as a
            zero-argument callable, called only with ``--debug``; a None value is not
            written. Other stages cannot depend on them.
        significant: config fields that enter the cache key. ``None`` means all fields except
            ``pipeline.cache.NOT_SIGNIFICANT`` and the config class's own ``NOT_SIGNIFICANT``.
        description: one line for listings.
    """

    name: str
    version: str
    inputs: tuple[str, ...]
    outputs: Mapping[str, str]
    config_cls: type
    run: Callable[[dict[str, Any], Any], Mapping[str, Any]]
    debug_outputs: Mapping[str, str] = field(default_factory=dict)
    significant: tuple[str, ...] | None = None
    description: str = ""

    def __post_init__(self) -> None:
        check_name("stage name", self.name)
        where = f"stage {self.name!r}"
        if not isinstance(self.version, str) or not self.version:
            raise GraphError(f"{where}: version must be a non-empty str such as '1', "
                             f"got {self.version!r}")
        if isinstance(self.inputs, str):
            raise GraphError(f"{where}: inputs must be a tuple of names, got the str "
                             f"{self.inputs!r} (missing a trailing comma?)")
        # Normalise containers (frozen, hence object.__setattr__) so callers may pass lists.
        object.__setattr__(self, "inputs", tuple(self.inputs))
        object.__setattr__(self, "outputs", dict(self.outputs))
        object.__setattr__(self, "debug_outputs", dict(self.debug_outputs))
        for name in self.inputs:
            check_name(f"{where}: input", name)
        if len(set(self.inputs)) != len(self.inputs):
            raise GraphError(f"{where}: inputs {self.inputs} list a name twice")
        if not self.outputs:
            raise GraphError(f"{where}: declares no outputs; the cache needs at least one")
        for name, kind in {**self.outputs, **self.debug_outputs}.items():
            check_name(f"{where}: output", name)
            try:
                get_kind(kind)
            except ValueError as exc:
                raise GraphError(f"{where}: output {name!r}: {exc}") from None
        both = set(self.outputs) & set(self.debug_outputs)
        if both:
            raise GraphError(f"{where}: {sorted(both)} are both outputs and debug outputs")
        if not (isinstance(self.config_cls, type) and dataclasses.is_dataclass(self.config_cls)
                and self.config_cls.__dataclass_params__.frozen):
            raise GraphError(f"{where}: config_cls must be a frozen dataclass type, "
                             f"got {self.config_cls!r}")
        if not callable(self.run):
            raise GraphError(f"{where}: run must be callable, got {self.run!r}")
        if self.significant is not None:
            object.__setattr__(self, "significant", tuple(self.significant))
            names = {f.name for f in dataclasses.fields(self.config_cls)}
            unknown = sorted(set(self.significant) - names)
            if unknown:
                raise GraphError(f"{where}: significant fields {unknown} are not fields of "
                                 f"{self.config_cls.__name__}; fields: {sorted(names)}")


class Graph:
    """A validated DAG of stages, in a deterministic topological order.

    Args:
        stages: the stages, in any order; ties in the topological order keep this order.
        item_inputs: artifacts that item discovery provides per item (name -> kind used to
            load the file), e.g. ``{"image": "image_rgb", "cloth_segmentation": "png"}``.
        optional_item_inputs: names among ``item_inputs`` that an item may lack (e.g.
            ``("instance_segmentation",)``). A stage then receives ``None`` for it, and its
            cache key records the input as absent (``pipeline.cache.ABSENT_INPUT``), so
            adding the file later reruns the stage. A required item input an item lacks
            fails the stages that read it.

    Raises:
        GraphError: duplicate stage or output names, an input nobody provides, a debug
            output used as an input, an optional item input that is not an item input, or a
            cycle. The message names the stage and artifact.
    """

    def __init__(self, stages: Sequence[Stage], item_inputs: Mapping[str, str] | None = None,
                 optional_item_inputs: Sequence[str] = ()):
        self.item_inputs: dict[str, str] = dict(item_inputs or {})
        for name, kind in self.item_inputs.items():
            check_name("item input", name)
            get_kind(kind)
        if isinstance(optional_item_inputs, str):
            raise GraphError(f"optional_item_inputs must be a sequence of names, got the str "
                             f"{optional_item_inputs!r} (missing a trailing comma?)")
        self.optional_item_inputs: frozenset[str] = frozenset(optional_item_inputs)
        unknown = sorted(self.optional_item_inputs - set(self.item_inputs))
        if unknown:
            raise GraphError(f"optional item inputs {unknown} are not item inputs; item "
                             f"inputs: {sorted(self.item_inputs)}")
        self._by_name: dict[str, Stage] = {}
        for stage in stages:
            if not isinstance(stage, Stage):
                raise GraphError(f"expected Stage objects, got {stage!r}")
            if stage.name in self._by_name:
                raise GraphError(f"two stages are called {stage.name!r}")
            self._by_name[stage.name] = stage
        self._producer = self._index_producers()
        self._parents = self._resolve_inputs()
        self.stages: tuple[Stage, ...] = tuple(self._by_name[n] for n in self._toposort())

    # -- validation --------------------------------------------------------------------------

    def _index_producers(self) -> dict[str, str]:
        producer: dict[str, str] = {}
        for stage in self._by_name.values():
            for artifact in stage.outputs:
                if artifact in self.item_inputs:
                    raise GraphError(f"stage {stage.name!r} outputs {artifact!r}, which is "
                                     "also an item input; rename one of them")
                if artifact in producer:
                    raise GraphError(f"artifact {artifact!r} is produced by both stage "
                                     f"{producer[artifact]!r} and stage {stage.name!r}")
                producer[artifact] = stage.name
        return producer

    def _resolve_inputs(self) -> dict[str, tuple[str, ...]]:
        debug_owner = {a: s.name for s in self._by_name.values() for a in s.debug_outputs}
        parents: dict[str, tuple[str, ...]] = {}
        for stage in self._by_name.values():
            ups: list[str] = []
            for artifact in stage.inputs:
                if artifact in self.item_inputs:
                    continue
                if artifact in self._producer:
                    if self._producer[artifact] not in ups:
                        ups.append(self._producer[artifact])
                elif artifact in debug_owner:
                    raise GraphError(
                        f"stage {stage.name!r} needs {artifact!r}, a debug output of stage "
                        f"{debug_owner[artifact]!r}; debug outputs exist only with --debug, "
                        "so declare it as a regular output")
                else:
                    raise GraphError(
                        f"stage {stage.name!r} needs input {artifact!r}, which no stage "
                        f"produces and is not an item input; item inputs: "
                        f"{sorted(self.item_inputs)}, stage outputs: {sorted(self._producer)}")
            parents[stage.name] = tuple(ups)
        return parents

    def _toposort(self) -> list[str]:
        # Kahn's algorithm, scanning in declaration order so the order is reproducible.
        pending = dict(self._parents)
        order: list[str] = []
        while pending:
            ready = [n for n, ups in pending.items() if all(u in order for u in ups)]
            if not ready:
                raise GraphError(f"the stages form a cycle: {' -> '.join(self._find_cycle())}")
            order.extend(ready)
            for name in ready:
                del pending[name]
        return order

    def _find_cycle(self) -> list[str]:
        visiting: list[str] = []
        done: set[str] = set()

        def visit(name: str) -> list[str] | None:
            if name in visiting:
                return visiting[visiting.index(name):] + [name]
            if name in done:
                return None
            visiting.append(name)
            for up in self._parents[name]:
                cycle = visit(up)
                if cycle:
                    return cycle
            visiting.pop()
            done.add(name)
            return None

        for name in self._by_name:
            cycle = visit(name)
            if cycle:
                # visit() walks consumer -> producer; report it in data-flow order.
                return cycle[::-1]
        raise AssertionError("toposort found no order but there is no cycle")

    # -- queries -----------------------------------------------------------------------------

    @property
    def names(self) -> tuple[str, ...]:
        """Stage names in topological order."""
        return tuple(s.name for s in self.stages)

    def stage(self, name: str) -> Stage:
        """The stage called ``name``; the error lists the stages."""
        try:
            return self._by_name[name]
        except KeyError:
            raise GraphError(f"unknown stage {name!r}; stages: {list(self.names)}") from None

    def producer(self, artifact: str) -> str | None:
        """Name of the stage that outputs ``artifact``; None for item inputs."""
        return self._producer.get(artifact)

    def artifact_kind(self, artifact: str) -> str:
        """Kind of an item input or of a (regular) stage output."""
        if artifact in self.item_inputs:
            return self.item_inputs[artifact]
        return self._by_name[self._producer[artifact]].outputs[artifact]

    def parents(self, name: str) -> tuple[str, ...]:
        """Stages whose outputs ``name`` reads directly."""
        self.stage(name)
        return self._parents[name]

    def upstream(self, name: str) -> tuple[str, ...]:
        """All stages ``name`` depends on, directly or not, in topological order."""
        seen: set[str] = set()
        todo = list(self.parents(name))
        while todo:
            up = todo.pop()
            if up not in seen:
                seen.add(up)
                todo.extend(self._parents[up])
        return tuple(n for n in self.names if n in seen)

    def downstream(self, name: str) -> tuple[str, ...]:
        """All stages that depend on ``name``, directly or not, in topological order."""
        self.stage(name)
        return tuple(n for n in self.names if name in self.upstream(n))

    def select(self, stage: str | None = None, from_stage: str | None = None,
               until: str | None = None) -> tuple[str, ...]:
        """Stages a run should (re)compute, in topological order.

        ``stage``: that stage only. ``from_stage``: it and everything downstream.
        ``until``: it and everything upstream. ``from_stage`` and ``until`` combine
        (the stages between them). Nothing given: all stages.
        """
        if stage is not None and (from_stage is not None or until is not None):
            raise GraphError("--stage cannot be combined with --from/--until")
        if stage is not None:
            return (self.stage(stage).name,)
        chosen = set(self.names)
        if from_stage is not None:
            chosen &= {from_stage, *self.downstream(from_stage)}
        if until is not None:
            chosen &= {until, *self.upstream(until)}
        if not chosen:
            raise GraphError(f"no stage lies between --from {from_stage!r} and "
                             f"--until {until!r}")
        return tuple(n for n in self.names if n in chosen)

    def required(self, selected: Sequence[str]) -> tuple[str, ...]:
        """``selected`` plus everything they depend on, in topological order."""
        need = set(selected)
        for name in selected:
            need.update(self.upstream(name))
        return tuple(n for n in self.names if n in need)

    def __repr__(self) -> str:
        return f"Graph({' -> '.join(self.names)}; item inputs {sorted(self.item_inputs)})"
