"""The table's reference colour: measured over the training views as the detector measures a frame, and
written into a weights directory's config where the detector's white balance reads it."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from perception import propose_objects
from perception.models.embedded import DEFAULT_WEIGHTS
from perception.white_balance import support_reference
from sim import SceneSpec, SimWorld
from training.embedded.support_reference import main, measure_support_rgb


def _default_view_table(seed: int) -> tuple[float, float, float]:
    """The table's colour as the proposals measure it in scene ``seed`` from the default camera."""
    world = SimWorld(SceneSpec(seed=seed, num_objects=6))
    try:
        table = propose_objects(world.render()).table_rgb
    finally:
        world.close()
    assert table is not None
    return table


def test_the_reference_is_the_tables_colour_in_the_training_views() -> None:
    measured = measure_support_rgb(scenes=1, seed=100000, views=3)
    assert measured["support_reference"]["frames"] == 3
    default_view = _default_view_table(100000)
    # the training views jitter the light, so the median sits near, not on, the default view's table
    np.testing.assert_allclose(measured["support_rgb"], default_view, rtol=0.1)


def test_only_the_jittered_views_are_measured_and_random_views_are_left_out() -> None:
    with_random = measure_support_rgb(scenes=1, seed=100000, views=3, random_views=1)
    jittered_only = measure_support_rgb(scenes=1, seed=100000, views=2)
    assert with_random == jittered_only, "the random cameras vary their exposure on purpose"
    with pytest.raises(ValueError, match="jittered view"):
        measure_support_rgb(scenes=1, seed=100000, views=2, random_views=2)


def test_the_command_writes_the_reference_into_the_weights_config(tmp_path: Path) -> None:
    weights = tmp_path / "weights"
    weights.mkdir()
    config = json.loads((DEFAULT_WEIGHTS.parent / "embedded.json").read_text())
    config.pop("support_rgb", None)
    (weights / "embedded.json").write_text(json.dumps(config))
    shutil.copy(DEFAULT_WEIGHTS, weights / DEFAULT_WEIGHTS.name)
    assert main(["--weights", str(weights), "--scenes", "1"]) == 0
    written = json.loads((weights / "embedded.json").read_text())
    assert support_reference(written) is not None
    assert written["support_reference"]["command"].endswith(f"--weights {weights} --scenes 1")
    assert written["bank"] == config["bank"], "the rest of the config is kept"


def test_a_directory_without_a_config_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["--weights", str(tmp_path)])
    assert exit_info.value.code == 2
    assert "embedded.json does not exist" in capsys.readouterr().err


def test_training_crops_are_cut_from_frames_balanced_to_the_reference() -> None:
    """Datagen balances a frame as ``Detector.prepare`` does: given a reference at half the table's
    colour, every crop comes out about half as bright; without one, the render is left as it is."""
    from training.embedded.datagen import DatagenConfig, render_scene_crops

    plain_cfg = DatagenConfig(num_scenes=1, seed=100000, views_per_scene=1)
    plain = render_scene_crops(100000, plain_cfg)
    table = _default_view_table(100000)
    half = (table[0] / 2, table[1] / 2, table[2] / 2)
    balanced = render_scene_crops(100000, DatagenConfig(num_scenes=1, seed=100000, views_per_scene=1, support_rgb=half))
    assert len(plain["rgb"]) == len(balanced["rgb"]) > 0
    np.testing.assert_array_equal(plain["extents"], balanced["extents"])  # geometry untouched
    ratio = balanced["rgb"].astype(np.float64).mean() / plain["rgb"].astype(np.float64).mean()
    assert 0.45 < ratio < 0.55
