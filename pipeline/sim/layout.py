"""Procedural room layouts: floor plan, walls, furniture and objects where such objects are.

The parts live in their own modules: ``floorplan`` (cells, wall runs, floor, ceiling and
walls), ``placement`` (``RoomBuilder``: instances, furniture and objects placed) and
``recipes`` (each room type's furnishing, ``build_room``). This module names them together.
"""

from __future__ import annotations

from pipeline.sim.floorplan import ROOM_SIZE, WALL_HEIGHT, G, WallRun
from pipeline.sim.placement import Instance, Placed, PlacementError, RoomBuilder
from pipeline.sim.recipes import FURNISH, build_room

__all__ = [
    "FURNISH",
    "G",
    "ROOM_SIZE",
    "WALL_HEIGHT",
    "Instance",
    "Placed",
    "PlacementError",
    "RoomBuilder",
    "WallRun",
    "build_room",
]
