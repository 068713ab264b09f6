"""What a plant's recording shows: the ``EntityTable`` every plant declares as ``recording``.

A plain description (entity paths, trace columns, colours), read by the recorder
(:mod:`pneuarm.sim.record`), so a plant can say what to draw without importing the recorder or
its heavy packages (rerun, pyarrow).
"""

from __future__ import annotations

from dataclasses import dataclass, field

Colour = tuple[int, int, int]


@dataclass(frozen=True)
class EntityTable:
    """What a plant's recording shows; entity paths are Rerun's."""

    app_id: str
    view: str  # origin of the 3-D view
    view_name: str
    series: dict[str, tuple]
    """entity -> (trace columns, series names, scale to display units[, view title]); without a
    title the view is named from the entity (``pressures/cylinder1_bar`` -> "cylinder1 (bar)").
    An entity whose first two columns are an axis and its reference (``theta13``,
    ``theta13_ref``) also gets a tracking-error plot beside it."""
    tabs: dict[str, int] = field(default_factory=dict)
    """tab name -> number of consecutive ``series`` entities in it (empty: one grid)"""
    static_boxes: dict[str, tuple[tuple[float, float, float], tuple[float, float, float], Colour]] = field(default_factory=dict)
    """entity -> (centre, half sizes, colour)"""
    boxes: dict[str, tuple[tuple, tuple[float, float, float], Colour]] = field(default_factory=dict)
    """entity -> (per axis (trace column or None, offset), half sizes, colour): a moving box"""
    box_stride: int = 10
    strips: dict[str, tuple[tuple[str, ...], Colour]] = field(default_factory=dict)
    """entity -> (frame sites the strip runs through, colour), at the trace's frame rate"""
    points: dict[str, tuple[tuple[str, str, str], float, Colour]] = field(default_factory=dict)
    """entity -> (x, y, z trace columns, radius, colour), at the frame rate"""
    pushes: str = ""  # entity of the push arrows at the frame sites ``push_<link>`` ("" = none)
    strikes: tuple = ()
    """(entity, (hand x, y, z trace columns), contact-force column): an arrow at the striking
    hand while it touches the robot, along the strike; () = none"""
    side_by_side: bool = True  # 3-D view beside the plots (else above the MPC plans)
    show_if_event: dict[str, str] = field(default_factory=dict)
    """MuJoCo body name -> event class name: draw the body only in runs with such an event"""
