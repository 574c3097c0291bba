"""Faults a hostile but realistic user injects into params.yaml, the simulator's command line and
the scene store: each is refused with one line naming the file or key, what is wrong and how to
mend it, or gives the right result."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pipeline.cli import main
from pipeline.config import STAGE_SECTIONS, ConfigError, compose, load_config
from pipeline.dvcgen import PACKAGES
from pipeline.sim.store import DamagedSceneError, get_scene, save_scene

REPO = Path(__file__).resolve().parents[1]
PARAMS = REPO / "params.yaml"


def params_copy(tmp_path: Path, edit, profile: str = "tiny") -> Path:
    """A params.yaml of ``profile`` composed from conf/ and changed by ``edit(data)``."""
    data = compose(profile, REPO / "conf")
    edit(data)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def conf_copy(tmp_path: Path, name: str, edit) -> Path:
    """A copy of conf/ whose file ``name`` is changed by ``edit(text)``, with the params.yaml
    beside it; returns that params.yaml's path."""
    shutil.copytree(REPO / "conf", tmp_path / "conf")
    f = tmp_path / "conf" / name
    f.write_text(edit(f.read_text()))
    (tmp_path / "params.yaml").write_text(PARAMS.read_text())
    return tmp_path / "params.yaml"


def run(capsys, *argv) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def two_scene_params(tmp_path: Path) -> Path:
    """The tiny profile cut to two bathrooms (train and val), to keep `generate` fast."""

    def edit(d):
        d["scenes"].update(room_types=["bathroom"], test_per_room_type=0)

    return params_copy(tmp_path, edit)


# --- params.yaml ------------------------------------------------------------------------------


@pytest.mark.parametrize("profile", ["paper", "tiny", "default"])
def test_typo_in_a_top_level_section_is_refused_in_every_profile(tmp_path, capsys, profile):
    path = params_copy(tmp_path, lambda d: d.update(rendr=d.pop("render")), profile)
    with pytest.raises(ConfigError) as e:
        load_config(profile, path)
    msg = str(e.value)
    assert str(path) in msg and "'rendr'" in msg and "did you mean 'render'" in msg
    code, _, err = run(capsys, "scenes", "--profile", profile, "--params", path)
    assert code == 2 and "did you mean 'render'" in err and len(err.strip().splitlines()) == 1


def test_unknown_section_in_a_profile_is_refused(tmp_path):
    path = conf_copy(tmp_path, "profile/tiny.yaml", lambda t: t.replace("\nrender:", "\nrendr:"))
    with pytest.raises(ConfigError, match=r"'rendr' \(did you mean 'render'\?\)") as e:
        load_config("tiny", path)
    assert "profile/tiny.yaml" in str(e.value)


def test_unknown_key_in_a_profile_section_names_the_profile(tmp_path):
    path = conf_copy(tmp_path, "profile/tiny.yaml", lambda t: t.replace("{width: 64", "{widht: 64"))
    with pytest.raises(ConfigError, match=r"render\.widht \(did you mean 'width'\?\)") as e:
        load_config("tiny", path)
    assert "profile/tiny.yaml" in str(e.value)


def test_unknown_profile_is_refused_with_the_valid_ones(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown profile 'tinny' \(did you mean 'tiny'\?\)"):
        load_config("tinny", PARAMS)
    # A params file without conf/ beside it cannot be asked for another profile.
    path = params_copy(tmp_path, lambda d: None, "tiny")
    with pytest.raises(ConfigError, match="holds profile 'tiny', not 'paper'"):
        load_config("paper", path)
    assert load_config(None, path).profile == "tiny"


def test_params_with_profiles_inside_is_refused_by_name(tmp_path):
    path = params_copy(tmp_path, lambda d: d.update(profiles={"tiny": {}}))
    with pytest.raises(ConfigError, match="conf/profile/NAME.yaml"):
        load_config("tiny", path)


def test_unknown_key_in_a_typed_section_suggests_the_nearest(tmp_path):
    def edit(d):
        d["scenes"]["agent_radus"] = d["scenes"].pop("agent_radius")

    path = params_copy(tmp_path, edit, "paper")
    with pytest.raises(ConfigError) as e:
        load_config("paper", path)
    assert "scenes.agent_radus (did you mean 'agent_radius'?)" in str(e.value)
    assert str(path) in str(e.value)


def test_unknown_key_in_a_stage_section_names_where_it_was_set(tmp_path):
    from pipeline.rollouts.config import rollouts_config

    path = params_copy(tmp_path, lambda d: d["rollouts"].update(polcy="random"))
    with pytest.raises(ConfigError, match=r"rollouts\.polcy \(did you mean 'policy'\?\)") as e:
        rollouts_config(load_config("tiny", path))
    assert str(path) in str(e.value)


def test_a_section_that_is_not_a_mapping_is_refused(tmp_path):
    path = params_copy(tmp_path, lambda d: d.update(render=64))
    with pytest.raises(ConfigError, match="render: expected a mapping"):
        load_config("tiny", path)


def test_torn_params_yaml_names_the_file(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text(PARAMS.read_text()[:700] + "\n  bad: [unclosed\n")
    with pytest.raises(ConfigError, match="is not valid YAML"):
        load_config("tiny", path)


def test_section_registry_matches_every_section_call_in_the_code():
    """The sections params.yaml may hold are the typed ones plus those a stage parses with
    ``cfg.section("NAME")``: every such call is registered, and nothing else is."""
    call = re.compile(r"""\.section\(\s*["'](\w+)["']\s*\)""")
    found: dict[str, set[str]] = {}
    for folder in PACKAGES:
        for py in (REPO / folder).rglob("*.py"):
            module = ".".join(py.relative_to(REPO).with_suffix("").parts)
            for name in call.findall(py.read_text()):
                found.setdefault(name, set()).add(module)
    from pipeline.config import TYPED_SECTIONS

    parsed = {k: v for k, v in found.items() if k not in TYPED_SECTIONS}
    assert set(parsed) == set(STAGE_SECTIONS)
    for name, module in STAGE_SECTIONS.items():
        assert module in parsed[name], f"{name} is parsed in {parsed[name]}, not {module}"
    with pytest.raises(KeyError, match="STAGE_SECTIONS"):
        load_config("tiny", PARAMS).section("rendr")


# --- the simulator's command line -------------------------------------------------------------


@pytest.mark.parametrize("size", [["--width", "0"], ["--width=-64"], ["--height", "5000"]])
def test_render_size_is_checked_like_params(capsys, tmp_path, size):
    code, _, err = run(
        capsys, "render", "FloorPlan401", *size, "--out", tmp_path / "r.png",
        "--profile", "tiny", "--params", PARAMS,
    )  # fmt: skip
    assert code == 2 and "8..2048" in err and "--width" in err
    assert not (tmp_path / "r.png").exists()


@pytest.fixture(scope="module")
def store(tmp_path_factory, tiny_scene, tiny_cfg):
    root = tmp_path_factory.mktemp("scenes")
    for i in ("FloorPlan401", "FloorPlan421"):
        save_scene(tiny_scene(i), root, tiny_cfg)
    return root


def test_render_at_a_valid_size(capsys, tmp_path, store):
    import cv2

    png = tmp_path / "r.png"
    code, _, _ = run(
        capsys, "render", "FloorPlan401", "--width", "32", "--height", "24", "--out", png,
        "--scenes", store, "--profile", "tiny", "--params", PARAMS,
    )  # fmt: skip
    assert code == 0
    h, w = cv2.imread(str(png)).shape[:2]
    assert w == 3 * h * 32 // 24


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["topdown", "FloorPlan401", "--target", "Television"], "not a target of a bathroom"),
        (["topdown", "FloorPlan401", "--target", "Sink", "--path-from", "1|2|3|4"], "unknown state key"),
        (["render", "FloorPlan401", "--target", "Fridge"], "valid: ["),
        (["render", "FloorPlan401", "--state", "nope"], "keys look like"),
        (["render", "FloorPlan401", "--out", "."], "is a folder"),
        (["render", "FloorPlan401", "--out", "x.jpgg"], "name it *.png"),
        (["info", "FloorPlan431"], "valid ids"),
        (["export-savn", "Kitchen1", "x"], "valid ids"),
    ],
)  # fmt: skip
def test_bad_sim_arguments_exit_2_with_one_line(capsys, store, argv, expected):
    code, _, err = run(capsys, *argv, "--scenes", store, "--profile", "tiny", "--params", PARAMS)
    assert code == 2 and expected in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "argv",
    [
        ["generate", "--workers", "0"],
        ["generate", "--workers", "two"],
        ["episodes", "--split", "tset"],
    ],
)
def test_bad_numbers_and_choices_are_refused_by_the_parser(capsys, argv):
    with pytest.raises(SystemExit) as e:
        main([*argv, "--profile", "tiny", "--params", str(PARAMS)])
    assert e.value.code == 2
    assert argv[1] in capsys.readouterr().err


def test_export_savn_refuses_to_overwrite_without_the_flag(capsys, tmp_path, store):
    common = ("--scenes", store, "--profile", "tiny", "--params", PARAMS)
    out = tmp_path / "savn"
    assert run(capsys, "export-savn", "FloorPlan401", out, *common)[0] == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    code, _, err = run(capsys, "export-savn", "FloorPlan421", out, *common)
    assert code == 2 and str(out) in err and "--overwrite" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert run(capsys, "export-savn", "FloorPlan421", out, "--overwrite", *common)[0] == 0
    assert (out / "graph.json").read_bytes() != before["graph.json"]
    assert sorted(p.name for p in out.iterdir()) == sorted(before)  # no temporaries left


# --- the scene store ----------------------------------------------------------------------------


@pytest.fixture
def saved(tmp_path, tiny_scene, tiny_cfg):
    save_scene(tiny_scene("FloorPlan421"), tmp_path, tiny_cfg)
    return tmp_path, tmp_path / "FloorPlan421"


def test_truncated_tables_are_refused_by_name(capsys, saved, tiny_cfg):
    root, folder = saved
    tables = folder / "tables.npz"
    tables.write_bytes(tables.read_bytes()[: tables.stat().st_size // 2])
    with pytest.raises(DamagedSceneError) as e:
        get_scene("FloorPlan421", tiny_cfg, root)
    msg = str(e.value)
    assert str(tables) in msg and "FloorPlan421" in msg and "dvc repro scenes" in msg
    code, _, err = run(capsys, "info", "FloorPlan421", "--scenes", root, "--profile", "tiny",
                       "--params", PARAMS)  # fmt: skip
    assert code == 2 and "tables.npz" in err and "dvc repro scenes" in err


def test_tables_with_an_array_flipped_are_refused(saved, tiny_cfg):
    """A bit flipped inside a compressed entry fails its CRC or inflate."""
    root, folder = saved
    tables = folder / "tables.npz"
    data = bytearray(tables.read_bytes())
    data[len(data) // 3] ^= 0xFF
    tables.write_bytes(bytes(data))
    with pytest.raises(DamagedSceneError, match="tables.npz"):
        get_scene("FloorPlan421", tiny_cfg, root)


@pytest.mark.parametrize(
    "damage", ["torn", "empty", "wrong shape"], ids=["torn", "empty", "wrong-shape"]
)
def test_damaged_scene_json_is_refused_by_name(saved, tiny_cfg, damage):
    root, folder = saved
    meta = folder / "scene.json"
    text = meta.read_text()
    meta.write_text({"torn": text[: len(text) // 2], "empty": "", "wrong shape": "[1, 2]"}[damage])
    with pytest.raises(DamagedSceneError) as e:
        get_scene("FloorPlan421", tiny_cfg, root)
    assert str(meta) in str(e.value) and "dvc repro scenes" in str(e.value)


def test_scene_folder_without_its_description_is_refused(saved, tiny_cfg):
    root, folder = saved
    (folder / "scene.json").unlink()
    with pytest.raises(FileNotFoundError, match="scene.json is missing.*dvc repro scenes"):
        get_scene("FloorPlan421", tiny_cfg, root)


# --- the scenes stage's output --------------------------------------------------------------------


def generate(capsys, params: Path, out: Path) -> tuple[int, str]:
    code, _, err = run(capsys, "generate", "--out", out, "--workers", "1", "--profile", "tiny",
                       "--params", params)  # fmt: skip
    return code, err


def dead_pid() -> int:
    """The id of a process that has exited (what a killed run leaves in its temporaries)."""
    done = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    return int(done.stdout)


def tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_generate_twice_gives_the_same_bytes(capsys, tmp_path):
    params = two_scene_params(tmp_path)
    a, b = tmp_path / "a" / "scenes", tmp_path / "b" / "scenes"
    assert generate(capsys, params, a)[0] == 0 and generate(capsys, params, b)[0] == 0
    ta, tb = tree(a), tree(b)
    assert {"FloorPlan401/tables.npz", "FloorPlan421/scene.json", "manifest.json"} <= set(ta)
    assert ta == tb
    assert sorted(p.name for p in a.parent.iterdir()) == [".scenes.lock", "scenes"]


def test_generate_refuses_a_second_writer(capsys, tmp_path):
    params = two_scene_params(tmp_path)
    out = tmp_path / "scenes"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from pipeline.outputs import output_lock\n"
         f"with output_lock({str(out)!r}):\n print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True, cwd=REPO,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        code, err = generate(capsys, params, out)
    finally:
        holder.kill()
        holder.wait()
    assert code == 2 and str(out) in err and "another process" in err
    assert not out.exists()


def test_generate_cleans_a_killed_runs_temporaries(capsys, tmp_path):
    params = two_scene_params(tmp_path)
    out = tmp_path / "scenes"
    pid = dead_pid()
    stale = tmp_path / f"scenes.{pid}.tmp"
    (stale / "FloorPlan401").mkdir(parents=True)
    (stale / "FloorPlan401" / "tables.npz").write_bytes(b"half")
    assert generate(capsys, params, out)[0] == 0
    assert not stale.exists() and (out / "manifest.json").exists()
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]


def test_generate_replaces_an_old_store_but_not_a_foreign_folder(capsys, tmp_path):
    params = two_scene_params(tmp_path)
    out = tmp_path / "scenes"
    (out / "FloorPlan999").mkdir(parents=True)  # a scene of another profile: replaced, with no
    (out / "manifest.json").write_text("{}")  # leftovers that a reader could pick up
    assert generate(capsys, params, out)[0] == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "FloorPlan401",
        "FloorPlan421",
        "manifest.json",
    ]
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    code, err = generate(capsys, params, foreign)
    assert code == 2 and "manifest.json" in err and str(foreign) in err
    assert (foreign / "notes.txt").read_text() == "keep me"


def test_save_scene_cleans_a_killed_writers_temporary(tmp_path, tiny_scene, tiny_cfg):
    pid = dead_pid()
    (tmp_path / f"FloorPlan421.{pid}.tmp").mkdir()
    (tmp_path / f"FloorPlan421.{os.getpid()}.tmp.other").mkdir()  # not one of its names
    save_scene(tiny_scene("FloorPlan421"), tmp_path, tiny_cfg)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "FloorPlan421",
        f"FloorPlan421.{os.getpid()}.tmp.other",
    ]
