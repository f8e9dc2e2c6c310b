"""Joint-space values written for a plant, checked against it: one angle per manipulator link,
each within that joint's limits (``manipulator.links[i].joint.min/max``, rad).

Used wherever a file names joint angles: the config's ``control.q_0``, a scenario's or a
mission's ``initial.q`` (through :meth:`~uvmsd.config.engine.Section.fits`), and any other
named posture (``margin``: keep it that far inside the limits, e.g.
``control.joint_position_margin`` for a posture the arm is moved to).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

from uvmsd.config.engine import Issue


def joint_angle_issues(q: Sequence[float], manipulator: Any, at: tuple[str | int, ...],
                       margin: float = 0.0, margin_name: str = "") -> Iterator[Issue]:
    """Problems of the joint angles ``q`` (rad) for ``manipulator`` (a
    :class:`~uvmsd.config.schema.Manipulator`), at key path ``at``: the count, then each angle
    outside ``[min + margin, max - margin]`` of its joint (``margin_name`` says which key the
    margin comes from)."""
    links = manipulator.links
    if len(q) != len(links):
        yield Issue(at, f"{len(links)} joint angles (one per manipulator link, rad)",
                    f"{len(q)} number{'s' * (len(q) != 1)}")
        return
    inside = f" ({margin:g} rad inside: {margin_name})" if margin > 0 else ""
    for i, (angle, link) in enumerate(zip(q, links, strict=True)):
        lo, hi = link.joint.min + margin, link.joint.max - margin
        if not lo <= angle <= hi:
            yield Issue((*at, i), f"an angle in [{lo:g}, {hi:g}] rad, the limits of "
                        f"manipulator.links[{i}] ({link.name}){inside}", f"{angle:g}")
