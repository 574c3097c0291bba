"""Reading SAVN's release: where its files are, and each file checked as it is parsed.

Layout (``data.tar.gz`` of allenai/savn, or ``offline_data_with_images.tar.gz``)::

    data/thor_offline_data/FloorPlanN[_physics]/   grid.json, graph.json,
                                                   visible_object_map.json (or metadata.json),
                                                   resnet18_featuremap.hdf5, [images.hdf5]
    data/thor_glove/glove_map300d.hdf5             target class -> GloVe vector
    test_val_split/{room_type}_{val,test}.pkl      SAVN's evaluation episodes

Kitchens and living rooms are named ``FloorPlanN_physics`` in the release; bedrooms and
bathrooms ``FloorPlanN``. Every problem is a :class:`SavnFormatError` naming scene and file.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from pipeline.constants import CLASSES, HORIZONS, ROTATIONS
from pipeline.errors import UserError

OFFLINE_DIRS = (
    "thor_offline_data",
    "thor_offline_data_with_images",
    "thor_offlline_data_with_images",
)
GRID_FILE = "grid.json"
GRAPH_FILE = "graph.json"
VISIBILITY_FILE = "visible_object_map.json"
METADATA_FILE = "metadata.json"
FEATURES_FILE = "resnet18_featuremap.hdf5"
IMAGES_FILE = "images.hdf5"
GLOVE_FILE = "glove_map300d.hdf5"
FEATURE_SHAPE = (512, 7, 7)
"""ResNet-18's conv5 map at 224x224; SAVN stores it as (512, 7, 7) or (1, 512, 7, 7)."""

# AI2-THOR's object types (iTHOR), besides the classes of this project's simulator: a type in
# neither table is refused, so a corrupt or foreign id is not taken for an object.
AI2THOR_TYPES = (
    frozenset(
        """AlarmClock AluminumFoil Apple ArmChair BaseballBat BasketBall Bathtub BathtubBasin Bed
    Blinds Book Boots Bottle Bowl Box Bread ButterKnife CD Cabinet Candle Cart CellPhone Chair
    Cloth CoffeeMachine CoffeeMaker CoffeeTable CounterTop CreditCard Cup Curtains Desk DeskLamp
    Desktop DiningTable DishSponge DogBed Drawer Dresser Dumbbell Egg EggCracked Faucet
    FloorLamp Footstool Fork Fridge GarbageBag GarbageCan HandTowel HandTowelHolder HousePlant
    Kettle KeyChain Knife Ladle Lamp Laptop LaundryHamper LaundryHamperLid Lettuce LightSwitch
    Microwave Mirror Mug Newspaper Ottoman Painting Pan PaperTowel PaperTowelRoll Pen Pencil
    PepperShaker Pillow Plate Plunger Poster Pot Potato RemoteControl RoomDecor Safe SaltShaker
    ScrubBrush Shelf ShelvingUnit ShowerCurtain ShowerDoor ShowerGlass ShowerHead SideTable Sink
    SinkBasin SoapBar SoapBottle Sofa Spatula Spoon SprayBottle Statue Stool StoveBurner
    StoveKnob TVStand TableTopDecor TeddyBear Television TennisRacket TissueBox Toaster Toilet
    ToiletPaper ToiletPaperHanger ToiletPaperRoll Tomato Towel TowelHolder VacuumCleaner Vase
    Watch WateringCan Window WineBottle""".split()  # noqa: SIM905 (a table, read as words)
    )
    | frozenset(CLASSES[1:])
)
_NUMBER = r"[+-]?\d+(?:\.\d+)?"
_OBJECT_ID = re.compile(rf"^([A-Za-z]+)\|({_NUMBER})\|({_NUMBER})\|({_NUMBER})(?:\|.*)?$")


class SavnFormatError(UserError):
    """SAVN's release (or what stands for it) is missing a file or holds something unexpected."""


def problem(scene: str, path: Path | str, what: str) -> SavnFormatError:
    return SavnFormatError(f"{scene}: {path}: {what}")


# --- Locating ----------------------------------------------------------------------------------


def find_offline_dir(src: Path) -> Path:
    """The folder of per-scene folders: ``SRC``, ``SRC/thor_offline_data`` or ``SRC/data/...``."""
    src = Path(src)
    if not src.is_dir():
        raise SavnFormatError(
            f"{src} is not a folder (give SAVN's checkout, its data/, or thor_offline_data/)"
        )
    candidates = [src / d for d in OFFLINE_DIRS] + [src / "data" / d for d in OFFLINE_DIRS]
    for c in candidates:
        if c.is_dir():
            return c
    if any(src.glob("FloorPlan*")):
        return src
    looked = ", ".join(str(c) for c in candidates[:2])
    raise SavnFormatError(
        f"{src}: no SAVN offline data found (looked for {looked}, data/..., FloorPlan* folders)"
    )


def find_optional(src: Path, *relative: str) -> Path | None:
    """The first of ``SRC/rel``, ``SRC/data/rel``, ``SRC/../rel`` that exists."""
    src = Path(src)
    for rel in relative:
        for base in (src, src / "data", src.parent):
            if (base / rel).exists():
                return base / rel
    return None


def scene_folder(offline_dir: Path, scene_id: str) -> Path:
    for name in (scene_id, f"{scene_id}_physics"):
        if (offline_dir / name).is_dir():
            return offline_dir / name
    raise problem(scene_id, offline_dir, f"no scene folder {scene_id} or {scene_id}_physics")


def scene_id_of(name: str) -> str:
    """Release scene name (``FloorPlan28_physics``) -> this project's id (``FloorPlan28``)."""
    return name.removesuffix("_physics")


# --- Parsing -------------------------------------------------------------------------------------


def read_json(scene: str, path: Path):
    if not path.exists():
        raise problem(scene, path, "file is missing")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise problem(scene, path, f"not valid JSON ({e})") from None


def parse_state_key(scene: str, path: Path | str, key: str) -> tuple[int, int, int, int]:
    """``x|z|rotation|horizon`` -> (x cm, z cm, rotation, horizon), checked against SAVN's grid
    of rotations and horizons. Centimetres, so that keys compare exactly."""
    parts = str(key).split("|")
    try:
        if len(parts) != 4:
            raise ValueError
        x, z = (round(float(v) * 100) for v in parts[:2])
        rot, hor = (round(float(v)) for v in parts[2:])
    except ValueError:
        raise problem(scene, path, f"{key!r} is not a state key x|z|rotation|horizon") from None
    if rot % 360 not in ROTATIONS or hor not in HORIZONS:
        raise problem(
            scene,
            path,
            f"state {key!r}: rotation must be in {list(ROTATIONS)} and horizon in {list(HORIZONS)}",
        )
    return x, z, rot % 360, hor


def parse_object_id(
    scene: str, path: Path | str, object_id: str, any_type: bool = False
) -> tuple[str, tuple[float, float, float]]:
    """AI2-THOR's ``Type|x|y|z`` -> (type, centre). A type outside ``AI2THOR_TYPES`` is an
    error unless ``any_type``."""
    m = _OBJECT_ID.match(str(object_id))
    if not m:
        raise problem(scene, path, f"object id {object_id!r} is not Type|x|y|z")
    if m.group(1) not in AI2THOR_TYPES and not any_type:
        raise problem(
            scene,
            path,
            f"object id {object_id!r} has an unknown type {m.group(1)!r} (not an AI2-THOR object type; `import-savn --any-object-type` skips such objects)",
        )
    return m.group(1), (float(m.group(2)), float(m.group(3)), float(m.group(4)))


def read_graph(scene: str, folder: Path) -> tuple[list[str], list[tuple[str, str]]]:
    """Node names and directed edges of ``graph.json`` (networkx node-link data). SAVN reads it
    with ``node_link_graph(...).to_directed()``; its files keep the edges under ``links``
    (networkx >= 3.6 writes ``edges``): both are accepted."""
    import networkx as nx

    path = folder / GRAPH_FILE
    data = read_json(scene, path)
    if not isinstance(data, dict) or "nodes" not in data:
        raise problem(scene, path, "not networkx node-link data (no 'nodes')")
    key = "links" if "links" in data else "edges" if "edges" in data else None
    if key is None:
        raise problem(scene, path, "not networkx node-link data (no 'links' or 'edges')")
    try:
        graph = nx.node_link_graph(data, edges=key).to_directed()
    except (KeyError, TypeError, nx.NetworkXError) as e:
        raise problem(scene, path, f"not networkx node-link data ({e!r})") from None
    return [str(n) for n in graph.nodes], [(str(a), str(b)) for a, b in graph.edges]


def read_grid(scene: str, folder: Path) -> np.ndarray:
    """(P, 3) x, y, z of ``grid.json``."""
    path = folder / GRID_FILE
    data = read_json(scene, path)
    try:
        return np.array([[float(p["x"]), float(p["y"]), float(p["z"])] for p in data]).reshape(
            -1, 3
        )
    except (KeyError, TypeError, ValueError):
        raise problem(scene, path, "expected a list of {x, y, z} points") from None


def read_visibility(scene: str, folder: Path) -> tuple[dict[str, list[str]], Path]:
    """Object id -> state keys it is visible from, and the file it came from.

    ``visible_object_map.json`` maps objects to states; ``metadata.json`` (AI2-THOR's metadata
    per state) maps states to their objects, with a ``visible`` flag. SAVN tells the two apart
    by whether the first key's first field parses as a number (a state key) or not."""
    path = folder / VISIBILITY_FILE
    if not path.exists() and (folder / METADATA_FILE).exists():
        path = folder / METADATA_FILE
    if not path.exists():
        raise problem(scene, path, f"file is missing (nor is there a {METADATA_FILE})")
    data = read_json(scene, path)
    if not isinstance(data, dict):
        raise problem(scene, path, "expected a JSON object")
    if not data:
        return {}, path
    first = next(iter(data))
    try:
        float(first.split("|")[0])
        per_state = True
    except ValueError:
        per_state = False
    if not per_state:
        for oid, states in data.items():
            if not isinstance(states, list):
                raise problem(scene, path, f"{oid!r}: expected a list of state keys")
        return {str(k): [str(s) for s in v] for k, v in data.items()}, path
    out: dict[str, list[str]] = {}
    for state, meta in data.items():
        try:
            objects = meta["objects"]
            for o in objects:
                states = out.setdefault(str(o["objectId"]), [])
                if o.get("visible"):
                    states.append(str(state))
        except (KeyError, TypeError):
            raise problem(
                scene,
                path,
                f"state {state!r}: expected AI2-THOR metadata with objects[].objectId and .visible",
            ) from None
    return out, path


def open_hdf5(scene: str, path: Path):
    import h5py

    if not path.exists():
        raise problem(scene, path, "file is missing")
    try:
        return h5py.File(path, "r")
    except OSError as e:
        raise problem(scene, path, f"not a readable HDF5 file ({e})") from None


def feature_map(scene: str, path: Path, key: str, data) -> np.ndarray:
    """One state's feature map as (512, 7, 7) float32, its shape checked."""
    a = np.asarray(data)
    if a.shape == (1, *FEATURE_SHAPE):
        a = a[0]
    if a.shape != FEATURE_SHAPE:
        raise problem(
            scene,
            path,
            f"state {key}: feature map of shape {a.shape}, expected {FEATURE_SHAPE} (or (1, 512, 7, 7))",
        )
    return a.astype(np.float32)


def check_image(scene: str, path: Path, key: str, a: np.ndarray) -> np.ndarray:
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise problem(
            scene,
            path,
            f"state {key}: image of shape {a.shape} {a.dtype}, expected (H, W, 3) uint8",
        )
    return a


def read_glove(path: Path, classes) -> dict[str, np.ndarray]:
    """Target class -> 300-d vector from ``glove_map300d.hdf5`` (the classes it has)."""
    out = {}
    with open_hdf5("thor_glove", path) as f:
        for c in classes:
            if c in f:
                v = np.asarray(f[c][:], np.float32).reshape(-1)
                if not np.isfinite(v).all():
                    raise problem("thor_glove", path, f"{c}: NaN or Inf in the vector")
                out[c] = v
    dims = {len(v) for v in out.values()}
    if len(dims) > 1:
        raise problem("thor_glove", path, f"vectors of different sizes {sorted(dims)}")
    return out
