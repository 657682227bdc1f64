"""Pictures as the image encoder reads them: the part told from its background, and framed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from secad.data.images import frame_image, read_image
from secad.errors import InputError


def _picture(size: tuple[int, int] = (120, 90), background: float = 0.9) -> np.ndarray:
    """A grey rectangle with a darker band on a plain background, as an (H, W, 3) uint8 RGB image."""
    rgb = np.full((size[1], size[0], 3), round(background * 255), dtype=np.uint8)
    rgb[20:60, 30:100] = (90, 90, 90)
    rgb[20:30, 30:100] = (150, 140, 140)
    return rgb


def test_a_plain_background_alpha_channel_or_mask_tells_the_part(tmp_path: Path) -> None:
    rgb = _picture()
    Image.fromarray(rgb).save(tmp_path / "plain.jpg", quality=90)
    grey, mask = read_image(tmp_path / "plain.jpg")
    assert grey.shape == mask.shape == (90, 120)
    assert abs(int(mask.sum()) - 40 * 70) < 0.03 * 40 * 70  # JPEG blurs the edge by a pixel at most

    rgba = np.concatenate([np.full_like(rgb, 30), np.zeros((90, 120, 1), np.uint8)], axis=2)
    rgba[10:50, 10:40, 3] = 255  # the alpha channel's part, on a background as dark as the part
    Image.fromarray(rgba, mode="RGBA").save(tmp_path / "cutout.png")
    _, mask = read_image(tmp_path / "cutout.png")
    assert mask.sum() == 40 * 30 and mask[10:50, 10:40].all()

    cluttered = np.random.default_rng(0).integers(0, 255, (90, 120, 3), dtype=np.uint8)
    Image.fromarray(cluttered).save(tmp_path / "photo.png")
    with pytest.raises(InputError, match="no plain background.*--mask"):
        read_image(tmp_path / "photo.png")
    mask_image = np.zeros((90, 120), np.uint8)
    mask_image[5:25, 5:55] = 255
    Image.fromarray(mask_image).save(tmp_path / "photo_mask.png")
    _, mask = read_image(tmp_path / "photo.png", tmp_path / "photo_mask.png")
    assert mask.sum() == 20 * 50


def test_pictures_without_a_part_or_not_pictures_are_refused_by_name(tmp_path: Path) -> None:
    Image.fromarray(np.full((64, 64), 255, np.uint8)).save(tmp_path / "blank.png")
    with pytest.raises(InputError, match="blank.png: shows no part"):
        read_image(tmp_path / "blank.png")
    (tmp_path / "text.png").write_text("not a picture")
    with pytest.raises(InputError, match="text.png: not a readable image"):
        read_image(tmp_path / "text.png")
    Image.fromarray(_picture()).save(tmp_path / "part.png")
    Image.fromarray(np.zeros((10, 10), np.uint8)).save(tmp_path / "small_mask.png")
    with pytest.raises(InputError, match="small_mask.png: mask is 10x10, the image 120x90"):
        read_image(tmp_path / "part.png", tmp_path / "small_mask.png")
    with pytest.raises(InputError, match="no such file"):
        read_image(tmp_path / "missing.png")


def test_framing_centres_the_part_with_its_longer_side_at_the_fill() -> None:
    grey = np.full((90, 120), 0.9)
    grey[20:60, 30:100] = 0.35
    mask = grey < 0.5
    framed = frame_image(grey, mask, size=64, fill=0.75, background=1.0)
    assert framed.shape == (64, 64) and framed.dtype == np.float32
    part = framed < 0.9
    rows, columns = np.flatnonzero(part.any(axis=1)), np.flatnonzero(part.any(axis=0))
    assert abs((columns[-1] - columns[0] + 1) - 48) <= 1  # 70 px wide -> 0.75 * 64
    assert abs((rows[-1] - rows[0] + 1) - 48 * 40 / 70) <= 1.5
    assert abs((rows[0] + rows[-1]) / 2 - 31.5) <= 1 and abs((columns[0] + columns[-1]) / 2 - 31.5) <= 1
    assert framed[0, 0] == 1.0  # the picture's own background is replaced by the renders'
