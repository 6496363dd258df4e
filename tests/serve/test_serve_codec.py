"""Arrays and camera frames on the wire: exact round trips, and every lie a message can tell refused by name."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from smolmem.serve import wire_pb2 as wire
from smolmem.serve.codec import WireError, decode_image, decode_tensor, encode_image, encode_tensor

SERVE = Path(__file__).resolve().parents[2] / "smolmem" / "serve"


@pytest.mark.parametrize("dtype", ["float32", "float64", "int64", "int32", "uint8", "bool"])
def test_tensors_round_trip_exactly(dtype):
    rng = np.random.default_rng(0)
    a = (rng.normal(size=(3, 4, 5)) * 100).astype(dtype)
    b = decode_tensor(encode_tensor(a), "x")
    assert b.dtype == a.dtype and b.shape == a.shape and np.array_equal(a, b)


def test_a_tensor_whose_bytes_do_not_fit_its_shape_is_refused():
    msg = encode_tensor(np.zeros(6, np.float32))
    msg.data = msg.data[:-3]
    with pytest.raises(WireError, match="truncated or mislabelled"):
        decode_tensor(msg, "observation.state")
    with pytest.raises(WireError, match="dtype 'object'"):
        decode_tensor(wire.Tensor(dtype="object", shape=[1], data=b"\0" * 8), "observation.state")
    with pytest.raises(WireError, match="more than"):  # refused before allocating 8 TB
        decode_tensor(wire.Tensor(dtype="float64", shape=[1 << 20, 1 << 20], data=b""), "observation.state")
    with pytest.raises(WireError, match="negative"):
        decode_tensor(wire.Tensor(dtype="uint8", shape=[-1], data=b""), "x")
    with pytest.raises(WireError, match="cannot be sent"):
        encode_tensor(np.zeros(2, np.complex64))


@pytest.mark.parametrize("encoding", ["raw", "png"])
def test_lossless_frames_round_trip_exactly(encoding):
    img = np.random.default_rng(1).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    assert np.array_equal(decode_image(encode_image(img, encoding), "cam"), img)


def test_jpeg_frames_come_back_close():
    y, x = np.mgrid[0:64, 0:64]
    img = np.stack([x * 4, y * 4, (x + y) * 2], -1).astype(np.uint8)
    back = decode_image(encode_image(img, "jpeg"), "cam")
    assert back.shape == img.shape and np.abs(back.astype(int) - img).mean() < 3


def test_frames_that_lie_about_themselves_are_refused():
    img = np.zeros((32, 32, 3), np.uint8)
    raw = encode_image(img)
    raw.data = raw.data[:100]
    with pytest.raises(WireError, match="truncated"):
        decode_image(raw, "observation.images.top")
    png = encode_image(img, "png")
    png.height = 4000  # the header says 32x32
    with pytest.raises(WireError, match="declares"):
        decode_image(png, "observation.images.top")
    png = encode_image(img, "png")
    png.data = png.data[:20]
    with pytest.raises(WireError, match="not a readable png"):
        decode_image(png, "observation.images.top")
    with pytest.raises(WireError, match="not an image"):
        decode_image(wire.Image(encoding="raw", height=100000, width=100000, channels=3), "cam")
    with pytest.raises(WireError, match="encoding 'bmp'"):
        decode_image(wire.Image(encoding="bmp", height=2, width=2, channels=3, data=b"x"), "cam")


def test_the_generated_module_matches_wire_proto(tmp_path):
    """wire_pb2.py is what grpcio-tools makes of wire.proto (regenerate it after editing the .proto)."""
    proc = subprocess.run([sys.executable, "-m", "grpc_tools.protoc", f"-I{SERVE}", f"--python_out={tmp_path}",
                           str(SERVE / "wire.proto")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "wire_pb2.py").read_text() == (SERVE / "wire_pb2.py").read_text(), \
        "smolmem/serve/wire_pb2.py is stale: regenerate it (command at the top of wire.proto)"
