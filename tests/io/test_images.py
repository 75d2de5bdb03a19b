"""Sensor images from TIFF, PNG and JPEG: channel order, bit depth, encoding, errors."""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest
import tifffile
from PIL import Image, PngImagePlugin

from phenofuse.io.images import (
    InputError,
    SensorImage,
    encoding_of,
    image_format,
    image_issues,
    image_shape,
    image_summary,
    read_image,
)

JPEG = "gwhd2020_kaggle_sample/0a97d54ae.jpg"
PNG_RGBA = "gwhd2021_sample/0b1aa5d36f01c5b4ba7f147cd43b19e1512f0e5cb624a634c659192e34341796.png"


def _rgb12(seed: int = 0) -> np.ndarray:
    """A 12-bit RGB image whose channels differ (R ramp, G constant, B noise)."""
    rng = np.random.default_rng(seed)
    img = np.empty((40, 60, 3), np.uint16)
    img[..., 0] = np.linspace(0, 4095, 60, dtype=np.uint16)[None]
    img[..., 1] = 1234
    img[..., 2] = rng.integers(0, 4096, (40, 60))
    return img


def test_16_bit_png_keeps_its_values_and_rgb_order(tmp_path):
    img = _rgb12()
    path = tmp_path / "rgb.png"
    assert cv2.imwrite(str(path), img[..., ::-1])  # OpenCV writes B, G, R
    got = read_image(path, "rgb")
    assert isinstance(got, SensorImage) and got.dtype == np.uint16
    np.testing.assert_array_equal(got, img)  # lossless, R first
    assert got.file_format == "png" and encoding_of(got) == "linear"
    assert image_issues(got, 4095, "rgb") == []
    assert image_shape(path) == (40, 60, 3)
    m = image_summary(path)
    assert (m.dtype, m.maximum, m.encoding) == (np.uint16, 4095.0, "linear")


def test_tiff_reading_is_unchanged(tmp_path):
    img = _rgb12(1)
    tifffile.imwrite(tmp_path / "a.tif", img, photometric="rgb")
    got = read_image(tmp_path / "a.tif")
    np.testing.assert_array_equal(got, img)
    assert (got.file_format, got.encoding) == ("tiff", "linear")
    assert image_format(tmp_path / "a.tif") == "tiff"


def test_8_bit_png_is_srgb_unless_its_gamma_says_linear(tmp_path):
    img = (_rgb12(2) >> 4).astype(np.uint8)
    plain = tmp_path / "plain.png"
    Image.fromarray(img).save(plain)
    got = read_image(plain, "rgb")
    np.testing.assert_array_equal(got, img)
    assert encoding_of(got) == "srgb"
    assert [r for r, _ in image_issues(got, 255, "rgb")] == ["nonlinear_png:rgb"]
    info = PngImagePlugin.PngInfo()
    info.add(b"gAMA", struct.pack(">I", 100_000))  # gamma 1.0: linear
    linear = tmp_path / "linear.png"
    Image.fromarray(img).save(linear, pnginfo=info)
    assert encoding_of(read_image(linear)) == "linear"


def test_jpeg_is_read_as_rgb_and_flagged_nonlinear(shared_data):
    path = shared_data / JPEG
    got = read_image(path, "rgb_left")
    assert got.shape == (640, 640, 3) and got.dtype == np.uint8
    assert (got.file_format, got.encoding) == ("jpeg", "srgb")
    with Image.open(path) as im:
        pil = np.asarray(im.convert("RGB"), np.float64)
    # two JPEG decoders agree to about a grey level; swapped R and B would not
    assert np.abs(got - pil).mean() < 1.0
    assert np.abs(got[..., ::-1] - pil).mean() > 20.0
    issues = dict(image_issues(got, 255, "rgb_left"))
    assert "not physical" in issues["nonlinear_jpeg:rgb_left"]
    assert image_shape(path) == (640, 640, 3)
    # the flag rides on the image and its crops, not on numbers made from it
    assert encoding_of(got[10:20, 10:20]) == "srgb"
    assert encoding_of(got.astype(np.float32) / 255) == "linear"
    assert isinstance(got.mean(), float)


def test_rgba_png_drops_the_alpha_channel(shared_data):
    got = read_image(shared_data / PNG_RGBA, "rgb")
    assert got.shape == (1024, 1024, 3)
    with Image.open(shared_data / PNG_RGBA) as im:
        assert im.mode == "RGBA"
        np.testing.assert_array_equal(got, np.asarray(im)[..., :3])
    assert image_shape(shared_data / PNG_RGBA) == (1024, 1024, 3)


def test_unreadable_files_say_what_they_are(tmp_path):
    with pytest.raises(InputError) as e:
        read_image(tmp_path / "none.jpg", "rgb")
    assert e.value.reason == "missing:rgb"
    text = tmp_path / "notes.jpg"
    text.write_text("not an image")
    with pytest.raises(InputError) as e:
        read_image(text, "rgb")
    assert e.value.reason == "unreadable:rgb" and "TIFF, PNG or JPEG" in e.value.message
    broken = tmp_path / "broken.jpg"
    broken.write_bytes(b"\xff\xd8\xff\xe0" + b"\x00" * 64)  # JPEG header, no data
    with pytest.raises(InputError) as e:
        read_image(broken, "rgb")
    assert e.value.reason == "unreadable:rgb" and "JPEG" in e.value.message
