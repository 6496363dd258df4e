"""Arrays and camera frames to and from the wire: explicit dtype and shape, checked sizes, no pickle.

Every decode checks what a message declares against what it carries before it allocates anything from it,
so a truncated, oversized or lying message is a `WireError` that names the problem, never a crash.
"""

from __future__ import annotations

import io
import math

import numpy as np

from smolmem.serve import wire_pb2 as wire

DTYPES = {"float32": np.float32, "float64": np.float64, "int64": np.int64, "int32": np.int32, "uint8": np.uint8,
          "bool": np.bool_}
IMAGE_ENCODINGS = ("raw", "png", "jpeg")
MAX_IMAGE_SIDE = 4096


class WireError(ValueError):
    """A message that cannot be decoded: the text says which field is wrong and what was expected."""


def encode_tensor(array: np.ndarray) -> wire.Tensor:
    array = np.ascontiguousarray(array)
    name = array.dtype.name
    if name not in DTYPES:
        raise WireError(f"dtype {name} cannot be sent; use one of {sorted(DTYPES)}")
    return wire.Tensor(dtype=name, shape=list(array.shape), data=array.astype(array.dtype.newbyteorder("<")).tobytes())


def decode_tensor(msg: wire.Tensor, what: str, max_elements: int = 1 << 24) -> np.ndarray:
    if msg.dtype not in DTYPES:
        raise WireError(f"{what}: dtype {msg.dtype!r} is not one of {sorted(DTYPES)}")
    shape = tuple(int(s) for s in msg.shape)
    if any(s < 0 for s in shape):
        raise WireError(f"{what}: negative dimension in shape {shape}")
    count = math.prod(shape)
    if count > max_elements:
        raise WireError(f"{what}: shape {shape} has {count} elements, more than the {max_elements} allowed")
    dtype = np.dtype(DTYPES[msg.dtype]).newbyteorder("<")
    if len(msg.data) != count * dtype.itemsize:
        raise WireError(f"{what}: {len(msg.data)} bytes of data for shape {shape} in {msg.dtype} "
                        f"(expected {count * dtype.itemsize}): truncated or mislabelled")
    return np.frombuffer(msg.data, dtype=dtype).reshape(shape).astype(DTYPES[msg.dtype])


def encode_image(image: np.ndarray, encoding: str = "raw", jpeg_quality: int = 90) -> wire.Image:
    image = np.ascontiguousarray(image)
    if image.dtype != np.uint8 or image.ndim != 3:
        raise WireError(f"a camera frame must be HxWxC uint8, got {image.dtype} with shape {image.shape}")
    h, w, c = image.shape
    if encoding == "raw":
        data = image.tobytes()
    elif encoding in ("png", "jpeg"):
        from PIL import Image

        buf = io.BytesIO()
        kwargs = {"quality": jpeg_quality} if encoding == "jpeg" else {"compress_level": 1}
        Image.fromarray(image.squeeze(-1) if c == 1 else image).save(buf, format=encoding.upper(), **kwargs)
        data = buf.getvalue()
    else:
        raise WireError(f"image encoding {encoding!r} is not one of {IMAGE_ENCODINGS}")
    return wire.Image(encoding=encoding, height=h, width=w, channels=c, data=data)


def decode_image(msg: wire.Image, what: str) -> np.ndarray:
    h, w, c = int(msg.height), int(msg.width), int(msg.channels)
    if not (0 < h <= MAX_IMAGE_SIDE and 0 < w <= MAX_IMAGE_SIDE and c in (1, 3)):
        raise WireError(f"{what}: declared size {h}x{w}x{c} is not an image (sides 1..{MAX_IMAGE_SIDE}, 1 or 3 "
                        "channels)")
    if msg.encoding == "raw":
        if len(msg.data) != h * w * c:
            raise WireError(f"{what}: {len(msg.data)} bytes for a raw {h}x{w}x{c} frame (expected {h * w * c}): "
                            "truncated or mislabelled")
        return np.frombuffer(msg.data, dtype=np.uint8).reshape(h, w, c).copy()
    if msg.encoding not in IMAGE_ENCODINGS:
        raise WireError(f"{what}: encoding {msg.encoding!r} is not one of {IMAGE_ENCODINGS}")
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(msg.data)) as img:
            # the header's size is checked before any pixel is decoded (no decompression bombs)
            if img.size != (w, h) or img.format != msg.encoding.upper():
                raise WireError(f"{what}: the {img.format} file is {img.size[1]}x{img.size[0]}, the message "
                                f"declares {msg.encoding} {h}x{w}")
            array = np.asarray(img.convert("L" if c == 1 else "RGB"))
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:
        raise WireError(f"{what}: not a readable {msg.encoding} file ({exc})") from exc
    return array.reshape(h, w, c)
