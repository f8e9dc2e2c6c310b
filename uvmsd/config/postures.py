"""Named arm postures (the config's ``postures:`` section): name -> joint angles (rad).

::

    postures:
      home: [1.17, 1.27, -1.37, 1.45, 1.51, 0.84]   # where missions and scenarios start
      stow: [0.0, 2.6, -2.6, 0.0, 1.2, 0.0]

A posture has one angle per manipulator link and lies inside every joint's limits by at least
``control.joint_position_margin`` (the soft-limit band the controller pushes out of). Without a
``home`` entry, ``home`` is ``control.q_0`` (or all zero). Postures are where the daemon moves
the arm in joint space: ``home``/``stow``/``posture`` commands, ``uvmsd run --posture``, and a
plan whose start posture the arm is away from.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np

from uvmsd.config.engine import Issue

HOME = "home"


def posture_issues(cfg: Any) -> Iterator[Issue]:
    """Problems of ``cfg.postures`` against the plant's joints (one :class:`Issue` each, at
    ``postures.NAME`` or ``postures.NAME[i]``)."""
    links = cfg.manipulator.links
    margin = cfg.control.joint_position_margin
    for name, q in cfg.postures.items():
        if len(q) != len(links):
            yield Issue(("postures", name), f"{len(links)} joint angles (one per link), rad",
                        f"{len(q)}")
            continue
        for i, (value, link) in enumerate(zip(q, links, strict=True)):
            lo, hi = link.joint.min + margin, link.joint.max - margin
            if not lo <= value <= hi:
                yield Issue(
                    ("postures", name, i),
                    f"an angle in [{lo:g}, {hi:g}] rad ({link.name} limits "
                    f"[{link.joint.min:g}, {link.joint.max:g}] within "
                    f"control.joint_position_margin {margin:g})",
                    f"{value:g}",
                )


def postures(cfg: Any) -> dict[str, np.ndarray]:
    """The configured postures as arrays (rad), ``home`` defaulting to ``control.q_0`` (or
    zero)."""
    out = {name: np.array(q, float) for name, q in cfg.postures.items()}
    if HOME not in out:
        q_0 = cfg.control.q_0
        n = len(cfg.manipulator.links)
        out[HOME] = np.zeros(n) if q_0 is None else np.array(q_0, float)
    return out
