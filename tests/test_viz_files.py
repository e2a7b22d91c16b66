"""The atomic writes of gap.files and the figure and GIF writers of gap.viz.files."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from gap.envs import make_task_env
from gap.files import atomic_open, write_text
from gap.viz.files import save_gif


def test_gif_holds_every_rendered_frame_enlarged_and_close_in_colour(tmp_path):
    env = make_task_env(1)
    frames = [env.reset(seed=0)[0]["observation"]]
    env.action_space.seed(0)
    for _ in range(3):
        frames.append(env.step(env.action_space.sample())[0]["observation"])
    env.close()
    path = save_gif(frames, tmp_path / "episodes.gif", scale=3)
    assert [p.name for p in tmp_path.iterdir()] == ["episodes.gif"]  # no temporary left
    with Image.open(path) as gif:
        assert gif.n_frames == len(frames) and gif.size == (64 * 3, 64 * 3)
        assert gif.info["loop"] == 0 and gif.info["duration"] == 120
        for index, frame in enumerate(frames):
            gif.seek(index)
            shown = np.asarray(gif.convert("RGB")).astype(int)
            assert np.array_equal(shown[::3, ::3], shown[2::3, 2::3])  # 3 x 3 blocks
            assert np.abs(shown[::3, ::3] - frame).mean() < 3  # 256 colours per frame


def test_an_interrupted_atomic_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "sub" / "table.csv"
    write_text(target, "old\n")  # creates the folder
    with pytest.raises(RuntimeError), atomic_open(target) as file:
        file.write("half a table")
        raise RuntimeError("killed mid-write")
    assert target.read_text() == "old\n"
    assert [p.name for p in target.parent.iterdir()] == ["table.csv"]
    with atomic_open(target, binary=True) as file:
        file.write(b"new")
    assert target.read_bytes() == b"new"
