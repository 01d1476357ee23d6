"""The EXR files of a dataset: exact float32 round trip, and what is refused."""

from __future__ import annotations

import numpy as np
import OpenEXR
import pytest

from rsobench.dataset.exr import read_exr, write_exr


def test_round_trip_is_exact(tmp_path):
    image = np.random.default_rng(0).random((135, 240)).astype(np.float32)
    image[0, 0], image[1, 1] = 0.0, 1.0
    write_exr(tmp_path / "a.exr", image)
    back = read_exr(tmp_path / "a.exr")
    assert back.dtype == np.float32 and back.shape == (135, 240)
    np.testing.assert_array_equal(back, image)
    assert not list(tmp_path.glob("*.tmp"))


@pytest.mark.parametrize("shape", [(135,), (2, 135, 240), (135, 240, 3)])
def test_an_image_that_is_not_2d_is_refused(tmp_path, shape):
    with pytest.raises(ValueError, match=rf"image must be 2-D \(H, W\), got shape \({', '.join(map(str, shape))},?\)"):
        write_exr(tmp_path / "a.exr", np.zeros(shape, dtype=np.float32))
    assert not list(tmp_path.iterdir())


def test_a_file_without_the_y_channel_is_refused(tmp_path):
    rgb = np.zeros((8, 8, 3), dtype=np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"RGB": rgb}) as exr:
        exr.write(str(tmp_path / "rgb.exr"))
    with pytest.raises(ValueError, match=r"rgb.exr: no 'Y' channel \(has \['RGB'\]\)"):
        read_exr(tmp_path / "rgb.exr")
