"""A grid file: the sweep a ``seiko grid`` run performs, validated with pydantic v2.

A grid is two axes (the report's rows and columns), a list of controller modes, ``trials`` reaching
sequences per cell (seeded targets, the same in every cell and mode) and a base scenario. Each axis
sets one dotted key of the run's parameters, rooted at ``sequence`` (the reaching motion, e.g.
``sequence.speed`` in m/s) or ``scenario`` (any key of a scenario file, e.g.
``scenario.model_error.payload.mass`` in kg), its values given in ``unit`` and converted with
``scale`` (value × scale = SI). A mode sets the controller and its torque-limit switch. Nothing
in the code knows "speed" or "mass": another grid (a stiffness or mass error axis, another
effector) is a new file. Format: ``docs/scenarios.md`` ("Grid files"); the shipped example is
``scenarios/grids/fig7.yaml``.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, StrictBool, ValidationError, field_validator, model_validator

import seiko_teleop.scenarios as _shipped
from seiko_teleop.server.scenario import resolve_shipped
from seiko_teleop.server.scenario_checks import ScenarioError

GRIDS_DIR = Path(_shipped.__file__).resolve().parent / "grids"

Real = Annotated[float, Field(strict=False, allow_inf_nan=False)]
Positive = Annotated[float, Field(allow_inf_nan=False, gt=0)]
NonNegative = Annotated[float, Field(allow_inf_nan=False, ge=0)]
Range = tuple[Real, Real]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Axis(_Model):
    """One axis of the grid. ``key``: dotted path set per cell (``sequence.…`` or ``scenario.…``);
    ``values`` in ``unit``; the run gets ``value × scale`` (SI)."""

    name: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    label: str
    key: str = Field(pattern=r"^(sequence|scenario)(\.[a-z_][a-z0-9_]*)+$")
    unit: str = ""
    scale: Positive = 1.0
    values: list[Real] = Field(min_length=1)

    @field_validator("values")
    @classmethod
    def _distinct(cls, v):
        if len(set(v)) != len(v):
            raise ValueError("values must be distinct")
        return v

    def si(self, value: float) -> float:
        return float(value) * self.scale


class Mode(_Model):
    """A controller configuration compared on the same motions."""

    name: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    label: str
    controller: Literal["open_loop", "seiko", "admittance"]
    torque_limits: StrictBool = True        # SEIKO Controller eqs. (11i) and (12)


class Targets(_Model):
    """Uniform box of far targets in the world frame (m): x forward, y to the robot's left, z up."""

    x: Range
    y: Range
    z: Range

    @model_validator(mode="after")
    def _ordered(self):
        for k in ("x", "y", "z"):
            lo, hi = getattr(self, k)
            if lo > hi:
                raise ValueError(f"{k}: [{lo}, {hi}] is not an interval (low > high)")
        return self


class Sequence(_Model):
    """A reaching sequence: wait ``start`` s, move ``effector`` to the trial's target at ``speed``
    m/s, stay ``hold`` s after the time the move needs, return to the start position at the same
    speed, then ``settle`` s. The run lasts ``start + 2·distance/speed + hold + settle`` s."""

    effector: str
    speed: Positive = 0.1                   # m/s
    start: NonNegative = 1.0                # s
    hold: NonNegative = 1.0                 # s
    settle: NonNegative = 2.0               # s
    targets: Targets


class PaperCounts(_Model):
    """The paper's counts per mode (rows × columns, out of ``trials``) for the report."""

    source: str
    trials: int = Field(gt=0)
    counts: dict[str, list[list[int]]]


class Grid(_Model):
    """A whole grid file."""

    name: str
    description: str = ""
    seed: int = Field(ge=0)
    trials: int = Field(gt=0)
    rows: Axis
    columns: Axis
    modes: list[Mode] = Field(min_length=1)
    sequence: Sequence
    scenario: dict = {}                     # base scenario keys (robot, controller_gains, model_error, ...)
    # tables merged into the robot's TOML for every run of this grid (e.g. ``joints.effort``): the
    # retargeting, the controller and MuJoCo see the same robot
    robot_config: dict[str, dict] = {}
    paper: PaperCounts | None = None

    @model_validator(mode="after")
    def _consistent(self):
        names = [m.name for m in self.modes]
        if len(set(names)) != len(names):
            raise ValueError("modes: names must be distinct")
        if self.rows.name == self.columns.name:
            raise ValueError("rows.name and columns.name must differ")
        forbidden = {"name", "duration", "controller", "events", "stop_at_fall"} & set(self.scenario)
        if forbidden:
            raise ValueError(f"scenario: {', '.join(sorted(forbidden))} are set per run by the grid")
        if self.paper is not None:
            shape = (len(self.rows.values), len(self.columns.values))
            for mode, table in self.paper.counts.items():
                if mode not in names:
                    raise ValueError(f"paper.counts.{mode}: not a mode of this grid")
                if (len(table), *{len(r) for r in table}) != shape:
                    raise ValueError(f"paper.counts.{mode}: needs {shape[0]} rows of {shape[1]} counts")
        return self

    @property
    def axes(self) -> tuple[Axis, Axis]:
        return self.rows, self.columns

    @property
    def robot(self) -> str:
        from seiko_teleop.controller.robots import DEFAULT_ROBOT
        return str(self.scenario.get("robot", DEFAULT_ROBOT))

    def load_robot(self):
        """The grid's robot: ``scenario.robot``'s config with ``robot_config`` merged in (cached per process)."""
        import json

        from seiko_teleop.server.grid.task import robot_for
        return robot_for(self.robot, json.dumps(self.robot_config, sort_keys=True))

    def subset(self, rows: list[float] | None = None, columns: list[float] | None = None,
               trials: int | None = None, modes: list[str] | None = None) -> Grid:
        """The same grid (same name, seed and targets: its results resume into the full grid's file)
        restricted to some axis values, modes, or the first ``trials`` trials."""
        def pick(axis: Axis, values):
            if values is None:
                return axis, list(range(len(axis.values)))
            index = {float(v): i for i, v in enumerate(axis.values)}
            bad = [v for v in values if float(v) not in index]
            if bad:
                raise ScenarioError([(axis.name, f"{bad} not among the grid's values {axis.values}")])
            ix = [index[float(v)] for v in values]
            return axis.model_copy(update={"values": [axis.values[i] for i in ix]}), ix
        r, ri = pick(self.rows, rows)
        c, ci = pick(self.columns, columns)
        ms = self.modes if modes is None else [self.mode(m) for m in modes]
        if trials is not None and not 0 < trials <= self.trials:
            raise ScenarioError([("trials", f"must be in [1, {self.trials}], got {trials}")])
        paper = self.paper
        if paper is not None:
            paper = paper.model_copy(update={"counts": {m: [[t[i][j] for j in ci] for i in ri]
                                                        for m, t in paper.counts.items() if m in {x.name for x in ms}}})
        return self.model_copy(update={"rows": r, "columns": c, "modes": ms, "paper": paper,
                                       "trials": trials or self.trials})

    def mode(self, name: str) -> Mode:
        for m in self.modes:
            if m.name == name:
                return m
        raise KeyError(f"unknown mode {name!r}; known: {', '.join(m.name for m in self.modes)}")

    def parameters(self, row_value: float, column_value: float) -> dict:
        """``{"sequence": {...}, "scenario": {...}}`` of one cell: the base with both axes applied (SI)."""
        params = {"sequence": self.sequence.model_dump(mode="json"), "scenario": copy.deepcopy(self.scenario)}
        for axis, value in ((self.rows, row_value), (self.columns, column_value)):
            set_dotted(params, axis.key, axis.si(value))
        return params


def set_dotted(tree: dict, key: str, value) -> None:
    """Set ``tree["a"]["b"]["c"] = value`` for ``key == "a.b.c"``, creating the mappings on the way."""
    parts = key.split(".")
    node = tree
    for i, p in enumerate(parts[:-1]):
        child = node.setdefault(p, {})
        if not isinstance(child, dict):
            raise ScenarioError([(key, f"{'.'.join(parts[:i + 1])} is not a mapping")])
        node = child
    node[parts[-1]] = value


def resolve_grid(name_or_path: str | Path) -> Path:
    """A grid file path from a path or the name of a shipped grid (``fig7``)."""
    return resolve_shipped(name_or_path, GRIDS_DIR, "grid")


def parse_grid(data, source: str | None = None) -> Grid:
    """Validate a parsed grid document; :class:`ScenarioError` naming each bad field otherwise.
    Every cell's scenario is then built and checked against the robot (``server.grid.generator``)."""
    if not isinstance(data, dict):
        raise ScenarioError([("", f"a grid is a mapping of keys, got {type(data).__name__}")], source)
    try:
        return Grid.model_validate(data)
    except ValidationError as exc:
        errors = []
        for e in exc.errors():
            loc = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in e["loc"]).lstrip(".")
            msg = "unknown key" if e["type"] == "extra_forbidden" else e["msg"].removeprefix("Value error, ")
            head, sep, tail = msg.partition(": ")
            if sep and " " not in head:          # a whole-file check names its field first
                loc, msg = ".".join(x for x in (loc, head) if x), tail
            errors.append((loc, msg))
        raise ScenarioError(errors, source) from None


def load_grid(name_or_path: str | Path) -> Grid:
    """Load and validate a grid file (shipped name or path), every cell's scenario included."""
    from seiko_teleop.server.grid.generator import check_grid

    path = resolve_grid(name_or_path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ScenarioError([("yaml", f"invalid YAML: {exc}")], str(path)) from None
    grid = parse_grid(data, str(path))
    check_grid(grid, str(path))
    return grid
