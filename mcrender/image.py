"""Image output: linear OpenEXR and tone-mapped sRGB PNG.

Estimators produce linear radiance; tone mapping happens here, after averaging,
never per sample (clamping samples before averaging biases the estimate:
smallpt's flaw).

The EXR writer is a minimal, dependency-free writer of the OpenEXR 2 scanline
format: three FLOAT (32-bit) channels B, G, R (alphabetical, as the format
requires), no compression, one scanline per block. `read_exr` reads exactly
what `write_exr` writes (and other uncompressed float/half scanline files).
"""

import pathlib
import struct

import numpy as np

__all__ = ["linear_to_srgb", "read_exr", "save", "tonemap", "write_exr", "write_png"]

_MAGIC = 20000630
_PIXEL_TYPES = {1: np.float16, 2: np.float32}


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """The sRGB transfer function (IEC 61966-2-1) of linear values in [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def tonemap(image: np.ndarray, exposure: float = 1.0) -> np.ndarray:
    """Linear radiance to 8-bit sRGB: scale by `exposure`, clip to [0, 1], encode, quantize.

    Non-finite pixels are shown as magenta so that they cannot go unnoticed.
    """
    image = np.asarray(image, np.float64)
    bad = ~np.all(np.isfinite(image), axis=-1)
    out = np.round(255 * linear_to_srgb(np.nan_to_num(image * exposure))).astype(np.uint8)
    out[bad] = (255, 0, 255)
    return out


def write_png(path, image: np.ndarray, exposure: float = 1.0) -> None:
    """Write linear RGB `(H, W, 3)` as a tone-mapped sRGB PNG."""
    import matplotlib.image

    matplotlib.image.imsave(str(path), tonemap(image, exposure))


def _attribute(name: str, kind: str, data: bytes) -> bytes:
    return name.encode() + b"\0" + kind.encode() + b"\0" + struct.pack("<i", len(data)) + data


def write_exr(path, image: np.ndarray) -> None:
    """Write linear RGB `(H, W, 3)` as an uncompressed float32 OpenEXR file."""
    image = np.asarray(image, np.float32)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"`image` must have shape (H, W, 3), got {image.shape}.")
    height, width = image.shape[:2]
    channels = b"".join(c + b"\0" + struct.pack("<iiii", 2, 0, 1, 1) for c in (b"B", b"G", b"R"))
    box = struct.pack("<iiii", 0, 0, width - 1, height - 1)
    header = b"".join(
        [
            struct.pack("<ii", _MAGIC, 2),
            _attribute("channels", "chlist", channels + b"\0"),
            _attribute("compression", "compression", b"\0"),
            _attribute("dataWindow", "box2i", box),
            _attribute("displayWindow", "box2i", box),
            _attribute("lineOrder", "lineOrder", b"\0"),
            _attribute("pixelAspectRatio", "float", struct.pack("<f", 1.0)),
            _attribute("screenWindowCenter", "v2f", struct.pack("<ff", 0.0, 0.0)),
            _attribute("screenWindowWidth", "float", struct.pack("<f", 1.0)),
            b"\0",
        ]
    )
    line_bytes = width * 3 * 4
    table_end = len(header) + 8 * height
    offsets = table_end + np.arange(height, dtype=np.int64) * (8 + line_bytes)
    # Each scanline: y, byte count, then the channels one after another (B, G, R).
    planar = np.ascontiguousarray(image[:, :, ::-1].transpose(0, 2, 1)).astype("<f4")
    with open(path, "wb") as f:
        f.write(header)
        f.write(offsets.astype("<u8").tobytes())
        for y in range(height):
            f.write(struct.pack("<ii", y, line_bytes))
            f.write(planar[y].tobytes())


def read_exr(path) -> np.ndarray:
    """Read an uncompressed scanline OpenEXR file into a float32 `(H, W, channels)` array.

    Channels are returned in R, G, B order when those are present, else in the
    file's (alphabetical) order.
    """
    data = pathlib.Path(path).read_bytes()
    magic, _version = struct.unpack_from("<ii", data, 0)
    if magic != _MAGIC:
        raise ValueError(f"{path} is not an OpenEXR file (bad magic number).")
    pos, attrs = 8, {}
    while data[pos] != 0:
        name_end = data.index(b"\0", pos)
        kind_end = data.index(b"\0", name_end + 1)
        (size,) = struct.unpack_from("<i", data, kind_end + 1)
        start = kind_end + 5
        attrs[data[pos:name_end].decode()] = data[start : start + size]
        pos = start + size
    pos += 1
    if attrs["compression"] != b"\0":
        raise ValueError(f"{path} is compressed; read_exr reads only uncompressed files.")
    channels, chlist = [], attrs["channels"]
    i = 0
    while chlist[i] != 0:
        end = chlist.index(b"\0", i)
        (pixel_type,) = struct.unpack_from("<i", chlist, end + 1)
        channels.append((chlist[i:end].decode(), _PIXEL_TYPES[pixel_type]))
        i = end + 17
    x0, y0, x1, y1 = struct.unpack("<iiii", attrs["dataWindow"])
    width, height = x1 - x0 + 1, y1 - y0 + 1
    offsets = np.frombuffer(data, "<u8", height, pos)
    planes = {name: np.empty((height, width), np.float32) for name, _ in channels}
    for offset in offsets:
        (y,) = struct.unpack_from("<i", data, int(offset))
        p = int(offset) + 8
        for name, dtype in channels:
            n = width * np.dtype(dtype).itemsize
            planes[name][y - y0] = np.frombuffer(data, np.dtype(dtype).newbyteorder("<"), width, p)
            p += n
    names = [c for c in "RGB" if c in planes] or [name for name, _ in channels]
    return np.stack([planes[c] for c in names], axis=-1)


def save(path, image: np.ndarray, exposure: float = 1.0) -> pathlib.Path:
    """Write by extension: `.exr` linear float32, `.png` tone-mapped sRGB."""
    path = pathlib.Path(path)
    suffix = path.suffix.lower()
    if suffix == ".exr":
        write_exr(path, image)
    elif suffix == ".png":
        write_png(path, image, exposure)
    else:
        raise ValueError(f"Cannot write {path}: the extension must be .exr or .png.")
    return path
