"""A picture of a part as the image encoder reads it: grey, the part cut out, framed like the renders.

The part is told from the background by the image's alpha channel, a mask image, or else by the plain
background itself (the colour along the image's border). It is then cropped to its box and scaled so that
its longer side spans `fill` of a square image on the renders' background, which is how `secad render`
frames the training views (secad.data.render): the encoder sees inputs framed the same way whatever the
camera's distance or the photo's crop.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from secad.errors import InputError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")

# A pixel belongs to the part when its colour differs from the border's by more than this (0-1 scale):
# above JPEG noise and a render's anti-aliased background, below the contrast of a lit grey part.
BACKGROUND_DISTANCE = 0.06
# The border's colours spread less than this (standard deviation) on a plain background.
PLAIN_BACKGROUND_SPREAD = 0.05
# Specks of the mask smaller than this share of the part's largest piece are noise, not part.
SPECK_SHARE = 0.002


def is_image_file(path: str | Path) -> bool:
    """Whether the path names a picture `read_image` reads (by its suffix)."""
    return Path(path).suffix.lower() in IMAGE_SUFFIXES


def read_image(path: str | Path, mask_path: str | Path | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The picture's grey levels (H, W) in [0, 1] and the part's mask (H, W) of bools.

    The mask comes from `mask_path` (white is the part), else from an alpha channel that has any
    transparent pixel, else from a plain background. InputError naming the file when it cannot be read,
    when its background is not plain and no mask says where the part is, or when no part is in it.
    """
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    try:
        with Image.open(path) as opened:
            opened.load()
            picture = opened.convert("RGBA")
    except FileNotFoundError as error:
        raise InputError(path, "no such file") from error
    except (UnidentifiedImageError, OSError, ValueError) as error:
        raise InputError(path, f"not a readable image ({error})") from error
    rgba = np.asarray(picture, dtype=np.float64) / 255.0
    if min(rgba.shape[:2]) < 8:
        raise InputError(path, f"is {rgba.shape[1]}x{rgba.shape[0]} pixels, too small to show a part")
    grey = np.asarray(picture.convert("L"), dtype=np.float64) / 255.0
    if mask_path is not None:
        mask = _read_mask(Path(mask_path), grey.shape)
        source = f"the mask {mask_path}"
    elif rgba[..., 3].min() < 1.0:
        mask = rgba[..., 3] >= 0.5
        source = "its alpha channel"
    else:
        mask = _mask_from_background(rgba[..., :3], path)
        source = "its background"
    mask = _without_specks(mask)
    if mask.sum() < 16:
        raise InputError(path, f"shows no part: {source} leaves no object in it")
    if mask.all():
        raise InputError(path, f"shows no background around the part ({source} covers every pixel)")
    return grey, mask


def _read_mask(path: Path, shape: tuple[int, ...]) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as opened:
            mask = np.asarray(opened.convert("L"), dtype=np.float64) / 255.0
    except FileNotFoundError as error:
        raise InputError(path, "no such mask file") from error
    except (UnidentifiedImageError, OSError, ValueError) as error:
        raise InputError(path, f"not a readable mask image ({error})") from error
    if mask.shape != shape:
        raise InputError(path, f"mask is {mask.shape[1]}x{mask.shape[0]}, the image {shape[1]}x{shape[0]} pixels")
    return mask >= 0.5


def _mask_from_background(rgb: np.ndarray, path: Path) -> np.ndarray:
    border = np.concatenate([rgb[0], rgb[-1], rgb[:, 0], rgb[:, -1]])
    background = np.median(border, axis=0)
    spread = float(np.linalg.norm(border - background, axis=1).std())
    distance = np.linalg.norm(rgb - background, axis=-1)
    on_background = float((np.linalg.norm(border - background, axis=1) <= BACKGROUND_DISTANCE).mean())
    if spread > PLAIN_BACKGROUND_SPREAD or on_background < 0.9:
        raise InputError(path, "has no plain background to tell the part from: give --mask or an image whose "
                               "alpha channel is the part")
    return distance > BACKGROUND_DISTANCE


def _without_specks(mask: np.ndarray) -> np.ndarray:
    import cv2

    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if count <= 2:
        return mask
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.flatnonzero(areas >= SPECK_SHARE * areas.max()) + 1
    return np.isin(labels, keep)


def frame_image(grey: np.ndarray, mask: np.ndarray, size: int, fill: float, background: float) -> np.ndarray:
    """The part on a (size, size) float32 image of the renders' `background`, its box centred and its
    longer side spanning `fill` of the image."""
    import cv2

    rows, columns = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    top, bottom, left, right = rows[0], rows[-1] + 1, columns[0], columns[-1] + 1
    cut = np.where(mask, grey, background)[top:bottom, left:right].astype(np.float32)
    scale = fill * size / max(bottom - top, right - left)
    height, width = max(1, round((bottom - top) * scale)), max(1, round((right - left) * scale))
    interpolation = cv2.INTER_AREA if scale < 1.0 else cv2.INTER_LINEAR
    resized = cv2.resize(cut, (width, height), interpolation=interpolation)
    framed = np.full((size, size), background, dtype=np.float32)
    top, left = (size - height) // 2, (size - width) // 2
    framed[top : top + height, left : left + width] = resized[: size - top, : size - left]
    return framed
