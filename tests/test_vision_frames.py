"""Reading a session's frames: image folders and videos, synchronized, degrading per view."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import tomli_w

from jaxpose.errors import JaxposeError
from jaxpose.io.session import load_session
from jaxpose.vision.frames import FrameReader, frame_counts

W, H = 64, 48


def _frame(i: int, cam: int) -> np.ndarray:
    img = np.zeros((H, W, 3), np.uint8)
    img[:] = (20 * i + 10, 40 * cam + 20, 100)
    return img


def _session(root, cameras):
    root.mkdir(parents=True, exist_ok=True)
    data = {"recording": {"cameras": list(cameras), "fps": 70.0}}
    (root / "session.toml").write_text(tomli_w.dumps(data))
    (root / "videos").mkdir(exist_ok=True)
    return root


def _write_pngs(folder, cam, n, start=0):
    folder.mkdir(parents=True)
    for i in range(start, n):
        cv2.imwrite(str(folder / f"{i:06d}.png"), _frame(i, cam))


def _write_video(path, cam, n):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 70.0, (W, H))
    assert writer.isOpened()
    for i in range(n):
        writer.write(_frame(i, cam))
    writer.release()


@pytest.fixture()
def session(tmp_path):
    root = _session(tmp_path / "s", ["cam0", "cam1", "cam2"])
    _write_pngs(root / "videos" / "cam0", 0, 6)
    _write_video(root / "videos" / "cam1.mp4", 1, 6)
    _write_pngs(root / "videos" / "cam2", 2, 4)  # short camera
    (root / "videos" / "cam0" / "000002.png").write_bytes(b"not a png")  # corrupt image
    return load_session(root)


def test_frames_are_synchronized_by_index(session):
    with FrameReader(session) as reader:
        assert reader.frame_counts == (6, 6, 4)
        assert len(reader) == 6 and reader.n_common == 4
        for i in (0, 3, 1, 5, 4):  # random access, backwards too
            images = reader[i]
            if i != 2:
                np.testing.assert_array_equal(images[0], _frame(i, 0))
            # the video is lossy: compare mean colours
            np.testing.assert_allclose(images[1].mean((0, 1)), _frame(i, 1)[0, 0], atol=6)
            if i < 4:
                np.testing.assert_array_equal(images[2], _frame(i, 2))
        assert frame_counts(session) == {"cam0": 6, "cam1": 6, "cam2": 4}


def test_a_missing_short_or_corrupt_frame_is_none_with_a_reason(session):
    reader = FrameReader(session)
    images = reader[2]
    assert images[0] is None and images[1] is not None and images[2] is not None
    assert any("cam0" in p and "000002.png" in p for p in reader.problems[2])
    images = reader[5]
    assert images[2] is None and images[0] is not None
    assert any(p.startswith("cam2") for p in reader.problems[5])
    frames = list(reader)
    assert len(frames) == 6 and all(len(f) == 3 for f in frames)
    with pytest.raises(IndexError):
        reader[6]


def test_a_camera_without_video_is_an_error_naming_it(tmp_path):
    root = _session(tmp_path / "s", ["cam0", "camX"])
    _write_pngs(root / "videos" / "cam0", 0, 2)
    with pytest.raises(JaxposeError, match="camX"):
        FrameReader(load_session(root))


def test_a_corrupt_video_or_empty_folder_is_an_error_naming_it(tmp_path):
    root = _session(tmp_path / "s", ["cam0"])
    (root / "videos" / "cam0.mp4").write_bytes(b"\x00garbage" * 100)
    with pytest.raises(JaxposeError, match="cam0.mp4"):
        FrameReader(load_session(root))
    root2 = _session(tmp_path / "t", ["cam0"])
    (root2 / "videos" / "cam0").mkdir()
    with pytest.raises(JaxposeError, match="no images"):
        FrameReader(load_session(root2))


def test_image_numbering_is_shared_across_cameras(tmp_path):
    root = _session(tmp_path / "s", ["cam0", "cam1"])
    _write_pngs(root / "videos" / "cam0", 0, 5)
    _write_pngs(root / "videos" / "cam1", 1, 5, start=2)  # first two frames missing
    reader = FrameReader(load_session(root))
    assert reader.frame_counts == (5, 5)
    assert reader[0][1] is None and reader[1][1] is None
    np.testing.assert_array_equal(reader[3][1], _frame(3, 1))


def test_a_frame_of_another_size_is_left_out_not_used(tmp_path):
    """One 32x24 frame among 64x48 ones: that view is None for that frame, with the reason."""
    root = _session(tmp_path / "s", ["a", "b"])
    _write_pngs(root / "videos" / "a", 0, 4)
    _write_pngs(root / "videos" / "b", 1, 4)
    odd = root / "videos" / "a" / "000002.png"
    cv2.imwrite(str(odd), cv2.resize(_frame(2, 0), (W // 2, H // 2)))
    with FrameReader(load_session(root)) as reader:
        images = reader[2]
        assert images[0] is None and images[1].shape == (H, W, 3)
        assert any("000002.png" in p and "32x24" in p for p in reader.problems[2])
        assert reader[1][0].shape == (H, W, 3) and 1 not in reader.problems
