"""Camera capture through OpenCV: a webcam, a video file, or a folder of images (replay).

OpenCV is imported inside the functions, so importing this module loads nothing heavy.

>>> cap = open_capture("tests/data/frames", width_px=640, height_px=480)  # doctest: +SKIP
>>> image = cap.read()            # (480, 640, 3) uint8, BGR
>>> cap.close()

The requested resolution is checked on the first frame: a device or file that gives another
size raises :class:`~vservo.errors.InputError` naming both sizes (a webcam is asked for the
size first; files are not rescaled).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vservo.errors import InputError, VisionError

log = logging.getLogger(__name__)

#: File name endings read from an image folder, in sorted name order.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class Capture:
    """An open image source; use :func:`open_capture`.

    Attributes
    ----------
    source:
        What was opened (camera index, file or folder path) as text.
    kind:
        ``"camera"``, ``"video"`` or ``"folder"``.
    width_px, height_px:
        The checked frame size (pixels).
    """

    def __init__(
        self, source: str, kind: str, width_px: int, height_px: int, cap: Any, files: list[Path]
    ) -> None:
        self.source = source
        self.kind = kind
        self.width_px = width_px
        self.height_px = height_px
        self._cap = cap
        self._files = files
        self._index = 0
        self._first: NDArray[np.uint8] | None = None

    def _grab(self) -> NDArray[np.uint8]:
        import cv2

        if self.kind == "folder":
            if self._index >= len(self._files):
                raise VisionError(
                    f"{self.source}: no more images ({len(self._files)} in the folder)"
                )
            path = self._files[self._index]
            self._index += 1
            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if image is None:
                raise VisionError(f"{path}: OpenCV cannot read this image")
            return np.asarray(image, dtype=np.uint8)
        if self._cap is None:
            raise VisionError(f"{self.source}: the capture is closed")
        ok, image = self._cap.read()
        if not ok or image is None:
            what = (
                "the video has no more frames"
                if self.kind == "video"
                else "no frame from the camera"
            )
            raise VisionError(f"{self.source}: {what}")
        return np.asarray(image, dtype=np.uint8)

    def _check_size(self, image: NDArray[np.uint8]) -> NDArray[np.uint8]:
        if image.ndim == 2:
            import cv2

            image = np.asarray(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR), dtype=np.uint8)
        h, w = image.shape[:2]
        if (w, h) != (self.width_px, self.height_px):
            raise InputError(
                f"{self.source}: the {self.kind} gives {w}x{h} px images, but "
                f"{self.width_px}x{self.height_px} px were requested"
            )
        return image

    def read(self) -> NDArray[np.uint8]:
        """The next frame, (height_px, width_px, 3) uint8 BGR.

        Raises
        ------
        VisionError
            When the source has no more frames or the camera gives none.
        InputError
            When a frame has another size than requested.
        """
        if self._first is not None:
            image, self._first = self._first, None
            return image
        return self._check_size(self._grab())

    def close(self) -> None:
        """Release the device or file (safe to call twice)."""
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def __enter__(self) -> Capture:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_capture(source: str | int | Path, *, width_px: int = 640, height_px: int = 480) -> Capture:
    """Open a webcam (an index such as ``0`` or ``"0"``), a video file, or an image folder.

    Parameters
    ----------
    source:
        Camera index, path of a video file, or path of a folder of images (read in sorted
        name order, see :data:`IMAGE_SUFFIXES`).
    width_px, height_px:
        The frame size required (pixels). A webcam is asked for it; the first frame is read
        and checked in every case.

    Returns
    -------
    Capture

    Raises
    ------
    InputError
        Unknown source, empty folder, or a frame size other than requested.
    VisionError
        The device or file opens but gives no frame.
    """
    import cv2

    if width_px <= 0 or height_px <= 0:
        raise InputError(f"resolution must be positive, got {width_px}x{height_px} px")
    text = str(source)
    if isinstance(source, int) or text.isdigit():
        index = int(text)
        cap = cv2.VideoCapture(index)
        if not cap.isOpened():
            raise InputError(f"camera {index}: cannot open this camera index")
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, width_px)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height_px)
        capture = Capture(f"camera {index}", "camera", width_px, height_px, cap, [])
    else:
        path = Path(text)
        if path.is_dir():
            files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not files:
                raise InputError(f"{path}: no images ({', '.join(IMAGE_SUFFIXES)}) in this folder")
            capture = Capture(str(path), "folder", width_px, height_px, None, files)
        elif path.is_file():
            cap = cv2.VideoCapture(str(path))
            if not cap.isOpened():
                raise InputError(f"{path}: OpenCV cannot open this video file")
            capture = Capture(str(path), "video", width_px, height_px, cap, [])
        else:
            raise InputError(f"{text}: not a camera index, a video file or an image folder")
    try:
        capture._first = capture._check_size(capture._grab())
    except Exception:
        capture.close()
        raise
    log.info("opened %s (%s, %dx%d px)", capture.source, capture.kind, width_px, height_px)
    return capture
