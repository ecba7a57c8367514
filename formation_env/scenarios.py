"""Named scenarios: keyword arguments over :class:`formation_env.core.model.config.FormationConfig`, as plain data."""

from __future__ import annotations

import dataclasses
from typing import Any

from formation_env.core.model.config import FormationConfig
from formation_env.core.model.config_checks import MAX_ROBOTS
from formation_env.core.model.validators import integer

__all__ = ["SCENARIOS", "ConfigKeywordError", "make_config", "default_formation"]


class ConfigKeywordError(TypeError, ValueError):
    """An unknown keyword argument: a ``TypeError`` worded as Python's own (tools such as TorchRL's
    ``GymEnv`` probe keywords, catch only that and match its message), and a ``ValueError`` as before."""


def default_formation(n: int, spacing: float = 0.4, offset: float = 0.4) -> dict[str, Any]:
    """The paper's flexible triangle generalised to ``n`` robots: a zig-zag chain.

    Robot ``i`` sits ``i * spacing`` behind robot 0, alternately ``offset`` to the right and to
    the left of the path, and each robot is linked to the next.
    """
    return {
        "offsets": tuple(-offset if i % 2 == 0 else offset for i in range(n)),
        "edges": tuple((i, i + 1, -spacing) for i in range(n - 1)),
    }


# Named presets: keyword arguments over the defaults above. "paper-triangle" is the paper's Sec. IV.
SCENARIOS: dict[str, dict[str, Any]] = {
    "paper-triangle": {},
    "line-triangle": {"path": "line"},
    "circle-square": {
        "n_robots": 4,
        "path": "circle",
        "offsets": (-0.3, 0.3, 0.3, -0.3),
        "edges": ((0, 1, 0.0), (1, 2, -0.5), (2, 3, 0.0), (3, 0, 0.5)),
    },
    "figure8-column": {
        "n_robots": 4,
        "path": "figure8",
        "offsets": (0.0,) * 4,
        "max_steps": 400,
        "edges": ((0, 1, -0.5), (1, 2, -0.5), (2, 3, -0.5)),
    },
    "ellipse-chain-6": {"n_robots": 6, **default_formation(6)},
}


def make_config(scenario: str | None = None, **kwargs: Any) -> FormationConfig:
    """Build a config from a named preset overridden by keyword arguments.

    If ``n_robots`` is given without ``offsets`` and ``edges`` and differs from the preset's,
    the zig-zag chain of :func:`default_formation` is used for the new size.

    Raises:
        ValueError: for an unknown scenario, naming it.
        ConfigKeywordError: (a ``TypeError`` and a ``ValueError``) for an unknown keyword, naming it.
    """
    name = "paper-triangle" if scenario is None else scenario
    if not isinstance(name, str) or name not in SCENARIOS:
        raise ValueError(f"scenario: expected one of {sorted(SCENARIOS)}, got {scenario!r}")
    known = {f.name for f in dataclasses.fields(FormationConfig)} - {"scenario"}
    unknown = sorted(set(kwargs) - known)
    if unknown:
        # worded as Python's own TypeError, which tools match (TorchRL: "unexpected keyword argument 'frameskip'")
        named = "; ".join(f"unexpected keyword argument {k!r}" for k in unknown)
        raise ConfigKeywordError(f"{named} (expected some of {sorted(known)})")
    merged: dict[str, Any] = {**SCENARIOS[name]}
    n_preset = merged.get("n_robots", FormationConfig.n_robots)
    n = kwargs.get("n_robots", n_preset)
    if "n_robots" in kwargs:  # before a chain of n robots is generated (np.int64 is fine, 10**9 is not)
        n = integer("n_robots", n, 1, MAX_ROBOTS)
    if n != n_preset:
        generated = default_formation(n) if isinstance(n, int) and n >= 1 else {}
        for key in ("offsets", "edges"):
            if key not in kwargs:
                merged[key] = generated.get(key, merged.get(key))
    merged.update(kwargs)
    return FormationConfig(**merged, scenario=name)
