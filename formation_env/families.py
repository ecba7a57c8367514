"""Scenario families: a seeded generator of formation tasks, each one plain data that builds an env.

``generate(family, seed)`` draws one :class:`Scenario` from one ``np.random.default_rng(seed)``:
a path (closed: ellipse, circle, a smooth random closed curve, a figure eight; open: a line, a
gentle S-curve), a team of 3 to 8 robots, a formation graph (chain, ring, tree or a ring with
chords), offsets and spacings, and a speed. Offsets keep ``1 - q kappa_p(s) >= OFFSET_MARGIN``
along the whole path (away from every centre of curvature); spacings come from formation
positions drawn per robot, ``p_ij = s^c_j - s^c_i``, so they agree around every cycle. Every
scenario pads its observation to ``max_degree = DEGREE`` neighbour slots, so one policy's
observation fits all of them.

A scenario prints readably, round-trips exactly through JSON (:meth:`Scenario.to_json`,
:meth:`Scenario.from_json`) and builds a config or an env (:meth:`Scenario.config`,
:meth:`Scenario.make_env`). The named splits are in :mod:`formation_env.splits`.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from formation_env.core.model.config import FormationConfig
from formation_env.core.model.reference_paths import Circle, Ellipse, FigureEight, Line, Path, Waypoints

__all__ = ["Scenario", "generate", "FAMILIES", "GRAPHS", "DEGREE", "TEAM_SIZES", "SPEEDS", "OFFSET_MARGIN"]

FAMILIES = ("ellipse", "circle", "closed-curve", "figure8", "line", "s-curve")
CLOSED_FAMILIES = FAMILIES[:4]
GRAPHS = ("chain", "ring", "tree", "dense")  # dense: a ring with chords
TEAM_SIZES = (3, 8)  # inclusive
SPEEDS = (0.2, 0.6)  # [m/s] u_o
DEGREE = 4  # neighbour slots of every family scenario's observation (the densest graph's degree)
OFFSET_MARGIN = 0.5  # 1 - q kappa_p(s) >= this everywhere: no reference speed below 0.5 u_o
MAX_OFFSET = 0.8  # [m] |q_i|
GAP = (0.25, 0.55)  # [m] along-path gap between robots next to each other in the column
MIN_DISTANCE = 0.3  # [m] robots' formation points (s^c_i, q_i) at least this far apart
MAX_STEPS = 250  # 30 s at the default dt; open paths are long enough for it
DT = FormationConfig.dt
_DIGITS = 4  # drawn numbers are rounded (readable, exact in JSON); checks run on the rounded values


@dataclass(frozen=True)
class Scenario:
    """One formation task as plain data (JSON types only).

    Attributes:
        family: one of :data:`FAMILIES`.
        seed: the generator seed it came from (``generate(family, seed, n_robots)`` rebuilds it);
            also the seed of its benchmark episode.
        path: ``{"kind": ..., **parameters}``: ``ellipse`` (a, b, rotation), ``circle`` (radius),
            ``figure8`` (a, b, rotation), ``line`` (length, heading) or ``waypoints`` (points, closed).
        n_robots: team size.
        graph: the graph's kind, one of :data:`GRAPHS`.
        offsets: lateral offsets q_i [m].
        edges: ``(i, j, p_ij)`` with p_ij [m].
        speed: u_o [m/s].
        max_degree: neighbour slots of the observation.
        max_steps: episode length in steps.
        start_s: [m] arc length where the formation's leader starts (a figure eight's: the tip of a lobe,
            away from the crossing, where a robot's projection onto the path is ambiguous).
    """

    family: str
    seed: int
    path: dict[str, Any]
    n_robots: int
    graph: str
    offsets: tuple[float, ...]
    edges: tuple[tuple[int, int, float], ...]
    speed: float
    max_degree: int = DEGREE
    max_steps: int = MAX_STEPS
    start_s: float = 0.0

    @property
    def name(self) -> str:
        return f"{self.family}-n{self.n_robots}-{self.graph}-{self.seed}"

    def __str__(self) -> str:
        kind = self.path["kind"]
        params = ", ".join(f"{k}={_show(v)}" for k, v in self.path.items() if k != "kind")
        edges = ", ".join(f"{i}-{j}:{p:+.2f}" for i, j, p in self.edges)
        return (
            f"Scenario {self.name}: {kind}({params}), {self.n_robots} robots, {self.graph} graph [{edges}], "
            f"offsets ({', '.join(f'{q:+.2f}' for q in self.offsets)}) m, {self.speed:g} m/s, "
            f"{self.max_steps} steps, {self.max_degree} neighbour slots"
        )

    # ------------------------------------------------------------------ plain data
    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Scenario:
        d = dict(data)
        d["path"] = {k: ([list(map(float, p)) for p in v] if k == "points" else v) for k, v in d["path"].items()}
        d["offsets"] = tuple(float(q) for q in d["offsets"])
        d["edges"] = tuple((int(i), int(j), float(p)) for i, j, p in d["edges"])
        return cls(**d)

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @classmethod
    def from_json(cls, text: str) -> Scenario:
        return cls.from_dict(json.loads(text))

    # ------------------------------------------------------------------ env
    def make_path(self) -> Path:
        return build_path(self.path)

    def config(self, **overrides: Any) -> FormationConfig:
        """The :class:`FormationConfig` of this scenario, with keyword overrides of any of its fields."""
        kwargs: dict[str, Any] = dict(
            n_robots=self.n_robots,
            path=self.make_path(),
            offsets=self.offsets,
            edges=self.edges,
            speed=self.speed,
            max_degree=self.max_degree,
            max_steps=self.max_steps,
            start_s=self.start_s,
            scenario=self.name,
        )
        return FormationConfig(**{**kwargs, **overrides})

    def make_env(self, render_mode: str | None = None, **overrides: Any) -> Any:
        """A :class:`formation_env.FormationParallelEnv` of this scenario (keyword overrides as for :meth:`config`)."""
        from formation_env.parallel import FormationParallelEnv

        return FormationParallelEnv(config=self.config(**overrides), render_mode=render_mode)


def build_path(spec: dict[str, Any]) -> Path:
    """The :class:`Path` of a scenario's plain-data path spec."""
    p = {k: v for k, v in spec.items() if k != "kind"}
    kind = spec["kind"]
    if kind == "ellipse":
        return Ellipse(p["a"], p["b"], rotation=p["rotation"])
    if kind == "circle":
        return Circle(p["radius"])
    if kind == "figure8":
        return FigureEight(p["a"], p["b"], rotation=p["rotation"])
    if kind == "line":
        return Line(p["length"], heading=p["heading"])
    if kind == "waypoints":
        return Waypoints(np.asarray(p["points"], dtype=np.float64), closed=p["closed"])
    raise ValueError(f"path: unknown kind {kind!r}; expected ellipse, circle, figure8, line or waypoints")


def generate(family: str | None = None, seed: int = 0, n_robots: int | None = None) -> Scenario:
    """Draw one scenario, deterministically per ``(family, seed, n_robots)``.

    Args:
        family: one of :data:`FAMILIES`, or None to draw one.
        seed: seed of the one ``np.random.default_rng`` every draw comes from (a non-negative int).
        n_robots: team size in ``TEAM_SIZES``, or None to draw one.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {seed!r}")
    if family is not None and family not in FAMILIES:
        raise ValueError(f"family: expected one of {FAMILIES} or None, got {family!r}")
    lo, hi = TEAM_SIZES
    if n_robots is not None and (isinstance(n_robots, bool) or n_robots not in range(lo, hi + 1)):
        raise ValueError(f"n_robots: expected an integer in [{lo}, {hi}] or None, got {n_robots!r}")
    rng = np.random.default_rng(int(seed))
    family = str(rng.choice(FAMILIES)) if family is None else family
    n = int(rng.integers(lo, hi + 1)) if n_robots is None else int(n_robots)
    speed = round(float(rng.uniform(*SPEEDS)), 2)
    graph = str(rng.choice(GRAPHS[:3] if n == 3 else GRAPHS))  # three robots: a ring is the densest graph
    pairs = _graph(graph, n, rng)
    for _ in range(100):  # a path whose curvature leaves room for offsets, then a formation that fits it
        spec, path = _path(family, n, speed, rng)
        formation = _formation(n, path, rng)
        if formation is not None:
            break
    else:  # pragma: no cover - the ranges above leave ample room
        raise RuntimeError(f"generate: no formation fits family {family!r} (seed {seed})")
    sc, offsets = formation
    edges = tuple((i, j, _round(sc[j] - sc[i])) for i, j in pairs)  # consistent around every cycle
    start_s = _round(path.length / 4) if family == "figure8" else 0.0  # t = pi/2 of the lemniscate: a lobe's tip
    return Scenario(family, int(seed), spec, n, graph, offsets, edges, speed, start_s=start_s)


# ---------------------------------------------------------------------- the draws
def _round(x: float) -> float:
    return round(float(x), _DIGITS)


def _show(v: Any) -> str:
    if isinstance(v, list):
        return f"[{len(v)} points]"
    return f"{v:g}" if isinstance(v, float) else str(v)


def _span_limit(n: int) -> float:
    return (n - 1) * GAP[1]


def _path(family: str, n: int, speed: float, rng: np.random.Generator) -> tuple[dict[str, Any], Path]:
    rotation = _round(rng.uniform(0.0, math.pi))
    if family == "ellipse":
        a = _round(rng.uniform(1.5, 4.0))
        spec = {"kind": "ellipse", "a": a, "b": _round(a * rng.uniform(0.5, 0.9)), "rotation": rotation}
    elif family == "circle":
        spec = {"kind": "circle", "radius": _round(rng.uniform(1.5, 4.0))}
    elif family == "figure8":
        spec = {"kind": "figure8", "a": _round(rng.uniform(2.5, 4.5)), "b": _round(rng.uniform(2.5, 4.5))}
        spec["rotation"] = rotation
    elif family == "closed-curve":  # star-shaped about the origin, so the spline does not cross itself
        k = int(rng.integers(6, 10))
        angles = (np.arange(k) + rng.uniform(-0.25, 0.25, k)) * (2 * math.pi / k) + rotation
        radii = rng.uniform(2.0, 4.0) * rng.uniform(0.8, 1.2, k)
        points = np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=-1)
        spec = {"kind": "waypoints", "points": [[_round(x), _round(y)] for x, y in points], "closed": True}
    else:  # open: long enough for the episode's fastest virtual vehicle, the formation and its spread
        need = MAX_STEPS * 2.0 * speed * DT + _span_limit(n) + 2.0 * FormationConfig.init_s_noise + 2.0
        heading = _round(rng.uniform(-math.pi, math.pi))
        if family == "line":
            spec = {"kind": "line", "length": _round(math.ceil(need)), "heading": heading}
        else:  # gentle S-curve: a sine of small amplitude over wavelengths of 10-16 m
            wavelength, amplitude = rng.uniform(10.0, 16.0), rng.uniform(0.5, 1.5)
            x = np.linspace(0.0, math.ceil(need), int(math.ceil(need / wavelength * 8)) + 1)
            y = amplitude * np.sin(2 * math.pi * x / wavelength + rng.uniform(0, 2 * math.pi))
            c, s = math.cos(heading), math.sin(heading)
            points = [[_round(c * u - s * v), _round(s * u + c * v)] for u, v in zip(x, y)]
            spec = {"kind": "waypoints", "points": points, "closed": False}
    return spec, build_path(spec)


def _graph(kind: str, n: int, rng: np.random.Generator) -> list[tuple[int, int]]:
    """Edges ``(i, j)`` of a connected graph of maximum degree at most :data:`DEGREE`."""
    chain = [(i, i + 1) for i in range(n - 1)]
    if kind == "chain":
        return chain
    if kind == "tree":  # each robot joins an earlier one that has room
        edges, degree = [], [0] * n
        for i in range(1, n):
            parent = int(rng.choice([j for j in range(i) if degree[j] < DEGREE - 1]))
            edges.append((parent, i))
            degree[parent] += 1
            degree[i] += 1
        return edges
    ring = [*chain, (n - 1, 0)] if n > 2 else chain
    if kind == "ring":
        return ring
    edges, degree = list(ring), [2] * n  # dense: chords between robots not yet linked, degree <= DEGREE
    candidates = [(i, j) for i in range(n) for j in range(i + 2, n) if not (i == 0 and j == n - 1)]
    for m in rng.permutation(len(candidates)):
        i, j = candidates[m]
        if degree[i] < DEGREE and degree[j] < DEGREE and len(edges) < n + max(n // 2, 1):
            edges.append((i, j))
            degree[i] += 1
            degree[j] += 1
    return edges


def _formation(n: int, path: Path, rng: np.random.Generator) -> tuple[np.ndarray, tuple[float, ...]] | None:
    """Formation positions ``s^c`` (robot 0 at 0) and offsets, or None when this path leaves no room."""
    # 1 - q k >= margin for every k on the path: q <= (1 - margin) / k_max, q >= (1 - margin) / k_min
    q_hi = MAX_OFFSET if path.max_curvature <= 0 else min(MAX_OFFSET, (1 - OFFSET_MARGIN) / path.max_curvature)
    q_lo = -MAX_OFFSET if path.min_curvature >= 0 else max(-MAX_OFFSET, (1 - OFFSET_MARGIN) / path.min_curvature)
    if q_hi - q_lo < 0.6:  # too curved for a formation of any width
        return None
    for _ in range(200):
        column = -np.concatenate([[0.0], np.cumsum(rng.uniform(*GAP, n - 1))])  # from the front, backwards
        sc = column[rng.permutation(n)]
        sc = np.array([_round(v) for v in sc - sc[0]])
        q = np.array([_round(v) for v in rng.uniform(q_lo, q_hi, n)])
        if np.any(1.0 - q * np.where(q > 0, path.max_curvature, path.min_curvature) < OFFSET_MARGIN):
            continue  # rounding crossed the margin
        d = np.hypot(sc[:, None] - sc[None, :], q[:, None] - q[None, :]) + np.eye(n) * 1e9
        if d.min() >= MIN_DISTANCE and (not path.closed or np.ptp(sc) < path.length / 4):
            return sc, tuple(float(v) for v in q)
    return None
