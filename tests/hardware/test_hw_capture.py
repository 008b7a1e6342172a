"""Camera capture: image folders, video files, size checks, clear errors."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from vservo.errors import InputError, VisionError
from vservo.hardware.capture import open_capture


def _frames(n: int, w: int = 64, h: int = 48) -> list[np.ndarray]:
    rng = np.random.default_rng(3)
    return [rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8) for _ in range(n)]


def test_image_folder_replays_in_name_order(tmp_path: Path) -> None:
    frames = _frames(3)
    for i, f in reversed(list(enumerate(frames))):
        cv2.imwrite(str(tmp_path / f"frame_{i:03d}.png"), f)
    (tmp_path / "notes.txt").write_text("not an image")
    with open_capture(tmp_path, width_px=64, height_px=48) as cap:
        assert cap.kind == "folder"
        for f in frames:
            assert np.array_equal(cap.read(), f)  # PNG is lossless
        with pytest.raises(VisionError, match="no more images"):
            cap.read()


def test_wrong_size_is_a_clear_error(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "a.png"), _frames(1)[0])
    with pytest.raises(InputError, match=r"gives 64x48 px images, but 640x480 px were requested"):
        open_capture(tmp_path, width_px=640, height_px=480)


def test_video_file(tmp_path: Path) -> None:
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    assert writer.isOpened()
    frames = _frames(4)
    for f in frames:
        writer.write(f)
    writer.release()
    with open_capture(str(path), width_px=64, height_px=48) as cap:
        assert cap.kind == "video"
        got = [cap.read() for _ in range(4)]
        assert all(g.shape == (48, 64, 3) and g.dtype == np.uint8 for g in got)
        # MJPG is lossy: the frames are close to, not equal to, what was written.
        assert np.mean(np.abs(got[0].astype(float) - frames[0].astype(float))) < 60
        with pytest.raises(VisionError, match="no more frames"):
            cap.read()
    with pytest.raises(InputError, match="gives 64x48"):
        open_capture(str(path), width_px=32, height_px=24)


def test_bad_sources(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no images"):
        open_capture(tmp_path)
    with pytest.raises(InputError, match="not a camera index"):
        open_capture(tmp_path / "missing")
    (tmp_path / "bad.avi").write_text("not a video")
    with pytest.raises((InputError, VisionError)):
        open_capture(tmp_path / "bad.avi")
    with pytest.raises(InputError, match="positive"):
        open_capture(tmp_path, width_px=0)
    with pytest.raises(InputError, match="camera 97"):
        open_capture(97)
