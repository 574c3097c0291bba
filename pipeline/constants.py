"""Names defined once and used everywhere: actions, room types, targets, feature keys.

The action order, state-key format and target lists follow SAVN's offline AI2-THOR benchmark
(see ``shared/notes/savn-reference.md``); feature keys follow LeRobot's naming.
"""

from __future__ import annotations

# --- Actions (SAVN order; Done has index 5) ---------------------------------------------------
ACTIONS: tuple[str, ...] = (
    "MoveAhead",
    "RotateLeft",
    "RotateRight",
    "LookUp",
    "LookDown",
    "Done",
)
ACTION_INDEX: dict[str, int] = {name: i for i, name in enumerate(ACTIONS)}
MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT, LOOK_UP, LOOK_DOWN, DONE = range(6)
NUM_ACTIONS = len(ACTIONS)

# --- State space ------------------------------------------------------------------------------
GRID_SIZE = 0.25  # metres between neighbouring positions
ROTATIONS: tuple[int, ...] = (0, 45, 90, 135, 180, 225, 270, 315)
HORIZONS: tuple[int, ...] = (0, 30)  # degrees; 30 looks down


def state_key(x: float, z: float, rotation: int, horizon: int) -> str:
    """SAVN's state key, e.g. ``-2.25|-0.75|225|0``."""
    return f"{x:.2f}|{z:.2f}|{int(rotation):d}|{int(horizon):d}"


# --- Room types and targets (SAVN) ------------------------------------------------------------
ROOM_TYPES: tuple[str, ...] = ("kitchen", "living_room", "bedroom", "bathroom")
TARGETS: dict[str, tuple[str, ...]] = {
    "kitchen": ("Toaster", "Microwave", "Fridge", "CoffeeMaker", "GarbageCan", "Box", "Bowl"),
    "living_room": ("Pillow", "Laptop", "Television", "GarbageCan", "Box", "Bowl"),
    "bedroom": ("HousePlant", "Lamp", "Book", "AlarmClock"),
    "bathroom": ("Sink", "ToiletPaper", "SoapBottle", "LightSwitch"),
}
# AI2-THOR numbers its floor plans by room type; we keep that so SAVN tooling parses our ids.
SCENE_NUMBER_BASE: dict[str, int] = {
    "kitchen": 0,
    "living_room": 200,
    "bedroom": 300,
    "bathroom": 400,
}
SCENES_PER_ROOM_TYPE = 30  # FloorPlan{base+1} .. FloorPlan{base+30}
# SAVN's split by index within a room type: 1-20 train, 21-25 val, 26-30 test.
SPLIT_FIRST_INDEX: dict[str, int] = {"train": 1, "val": 21, "test": 26}
SPLIT_CAPACITY: dict[str, int] = {"train": 20, "val": 5, "test": 5}
SPLITS: tuple[str, ...] = ("train", "val", "test")

# --- Semantic classes -------------------------------------------------------------------------
# Class id 0 means "nothing" (a ray that left the scene). The table is global and stable, so
# semantic masks of all scenes share one labelling.
STRUCTURE_CLASSES: tuple[str, ...] = ("Floor", "Wall", "Ceiling", "Door", "Window")
FURNITURE_CLASSES: tuple[str, ...] = (
    "CounterTop",
    "Cabinet",
    "Stove",
    "DiningTable",
    "Chair",
    "Sofa",
    "ArmChair",
    "CoffeeTable",
    "TVStand",
    "Shelf",
    "Bed",
    "Nightstand",
    "Dresser",
    "Desk",
    "Toilet",
    "Bathtub",
    "Vanity",
    "FloorLamp",
    "Rug",
)
TARGET_CLASSES: tuple[str, ...] = tuple(
    sorted({name for names in TARGETS.values() for name in names})
)
DISTRACTOR_CLASSES: tuple[str, ...] = (
    "Mug",
    "Plate",
    "Bottle",
    "Apple",
    "Kettle",
    "Vase",
    "Painting",
    "Mirror",
    "Towel",
    "Candle",
    "RemoteControl",
    "CellPhone",
)
CLASSES: tuple[str, ...] = (
    ("None",) + STRUCTURE_CLASSES + FURNITURE_CLASSES + TARGET_CLASSES + DISTRACTOR_CLASSES
)
CLASS_INDEX: dict[str, int] = {name: i for i, name in enumerate(CLASSES)}


def category_of(cls: str) -> str:
    """``structure``, ``furniture``, ``target`` or ``distractor``: the group ``cls`` is in (the
    groups are disjoint)."""
    for category, group in (
        ("structure", STRUCTURE_CLASSES),
        ("furniture", FURNITURE_CLASSES),
        ("target", TARGET_CLASSES),
        ("distractor", DISTRACTOR_CLASSES),
    ):
        if cls in group:
            return category
    raise ValueError(f"unknown class {cls!r}; valid: {list(CLASSES[1:])}")


# --- LeRobot feature keys ---------------------------------------------------------------------
OBS_RGB = "observation.images.rgb"
OBS_DEPTH = "observation.depth"
OBS_SEMANTIC = "observation.semantic"
OBS_INSTANCE = "observation.instance"
OBS_STATE = "observation.state"
ACTION = "action"
# Rollout datasets (pipeline/rollouts): per-frame scene and SAVN state key, and the objects in
# view as fixed-size arrays padded with -1 (LeRobot features have one shape for every frame).
SCENE_ID = "scene_id"
STATE_KEY = "state_key"
APPEARANCE = "appearance"
"""Frame column: the appearance sample it was rendered under (``pipeline.sim.appearance``)."""
OBS_OBJECTS = (
    "observation.objects"  # prefix: .count .instance .class .box .pixels .distance .visible
)
