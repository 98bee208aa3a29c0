"""Image output: linear OpenEXR and tone-mapped sRGB PNG.

Estimators produce linear radiance; tone mapping happens here, after averaging,
never per sample (clamping samples before averaging biases the estimate:
smallpt's flaw).

The EXR writer is a minimal, dependency-free writer of the OpenEXR 2 scanline
format: FLOAT (32-bit) channels listed alphabetically (as the format requires), no
compression, one scanline per block. `save_exr` writes any named layers with
OpenEXR's channel names (`R, G, B` for the image, `stderr.R` ... for a layer
`stderr`, `depth.Y` for one channel) and metadata as string attributes;
`read_exr`/`read_exr_layers` read exactly what it writes (and other uncompressed
float/half scanline files).
"""

import pathlib
import struct

import numpy as np

__all__ = [
    "FORMATS",
    "check_output_path",
    "linear_to_srgb",
    "read_exr",
    "read_exr_layers",
    "save",
    "save_exr",
    "tonemap",
    "write_exr",
    "write_png",
]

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


def write_png(path, image: np.ndarray, exposure: float = 1.0, metadata=None) -> None:
    """Write linear RGB `(H, W, 3)` as a tone-mapped sRGB PNG (`metadata` as text chunks)."""
    import matplotlib.image

    text = {str(k): str(v) for k, v in (metadata or {}).items()}
    matplotlib.image.imsave(str(path), tonemap(image, exposure), metadata=text or None)


def _attribute(name: str, kind: str, data: bytes) -> bytes:
    return name.encode() + b"\0" + kind.encode() + b"\0" + struct.pack("<i", len(data)) + data


_RESERVED = {
    "channels",
    "compression",
    "dataWindow",
    "displayWindow",
    "lineOrder",
    "pixelAspectRatio",
    "screenWindowCenter",
    "screenWindowWidth",
    "tiles",
    "type",
    "name",
    "version",
    "chunkCount",
}
"""Header attributes the writer sets or that OpenEXR reserves: not usable as metadata."""

_CHANNELS = {1: ("Y",), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}
"""Channel names of a layer by its number of channels (OpenEXR's conventions)."""


def _layer_channels(name: str, array) -> dict[str, np.ndarray]:
    """`{channel name: (H, W) float32}` of one layer: `R, G, B` (`layer.R` ...), `Y`, `A`."""
    a = np.asarray(array, np.float32)
    if a.ndim == 2:
        a = a[..., None]
    label = "the default layer" if name == "" else f"layer {name!r}"
    if a.ndim != 3 or a.shape[2] not in _CHANNELS:
        raise ValueError(
            f"{label} must have shape (H, W), (H, W, 1), (H, W, 3) or (H, W, 4), got "
            f"{np.shape(array)}."
        )
    if "\0" in name or name.startswith(".") or name.endswith("."):
        raise ValueError(f"{label}: a layer name must not contain NUL or start/end with '.'.")
    prefix = f"{name}." if name else ""
    return {prefix + c: a[..., k] for k, c in enumerate(_CHANNELS[a.shape[2]])}


def _metadata_attributes(metadata) -> list[bytes]:
    """Each metadata item as an EXR `string` attribute (values written with `str`)."""
    out = []
    for key, value in (metadata or {}).items():
        key = str(key)
        if not key or "\0" in key or len(key.encode()) > 255 or key in _RESERVED:
            raise ValueError(
                f"The EXR metadata key {key!r} is not usable: it must be 1-255 bytes without "
                f"NUL and not one of OpenEXR's own attributes ({', '.join(sorted(_RESERVED))})."
            )
        out.append(_attribute(key, "string", str(value).encode()))
    return out


def save_exr(path, layers, metadata=None) -> pathlib.Path:
    """Write named layers as one uncompressed float32 OpenEXR file, with metadata.

    Channel names follow OpenEXR's layer convention: the layer `""` (the image) has
    channels `R`, `G`, `B` (`Y` for one channel, `R, G, B, A` for four), a layer `"name"`
    has `name.R`, `name.G`, `name.B` (`name.Y`, ...). Readers such as OpenEXR's and
    image viewers show them as layers. Metadata are written as `string` attributes of
    the header.

    **Arguments:**

    - `path`: the `.exr` file.
    - `layers`: `{name: array}`, each `(H, W)`, `(H, W, 1)`, `(H, W, 3)` or `(H, W, 4)`,
      all of the same `H, W`; e.g. `{"": rgb, "stderr": se, "albedo": a, "depth": d}`.
    - `metadata`: `{key: value}` written as strings (e.g. the integrator, spp, seed, render
      time), or `None`.

    **Returns:** the path written. Raises `ValueError` for bad shapes or names.
    """
    channels: dict[str, np.ndarray] = {}
    for name, array in layers.items():
        for channel, plane in _layer_channels(str(name), array).items():
            channels[channel] = plane
    if not channels:
        raise ValueError("`layers` is empty: there is nothing to write.")
    shapes = {plane.shape for plane in channels.values()}
    if len(shapes) != 1:
        raise ValueError(f"Every layer must have the same height and width, got {sorted(shapes)}.")
    (height, width), names = shapes.pop(), sorted(channels)  # EXR lists channels sorted
    attributes = _metadata_attributes(metadata)
    keys = [str(k) for k in (metadata or {})]
    long_names = max(len(n.encode()) for n in [*names, *keys]) > 31  # OpenEXR's flag
    chlist = b"".join(n.encode() + b"\0" + struct.pack("<iiii", 2, 0, 1, 1) for n in names)
    box = struct.pack("<iiii", 0, 0, width - 1, height - 1)
    header = b"".join(
        [
            struct.pack("<ii", _MAGIC, 2 | (0x400 if long_names else 0)),
            _attribute("channels", "chlist", chlist + b"\0"),
            _attribute("compression", "compression", b"\0"),
            _attribute("dataWindow", "box2i", box),
            _attribute("displayWindow", "box2i", box),
            _attribute("lineOrder", "lineOrder", b"\0"),
            _attribute("pixelAspectRatio", "float", struct.pack("<f", 1.0)),
            _attribute("screenWindowCenter", "v2f", struct.pack("<ff", 0.0, 0.0)),
            _attribute("screenWindowWidth", "float", struct.pack("<f", 1.0)),
            *attributes,
            b"\0",
        ]
    )
    line_bytes = width * len(names) * 4
    table_end = len(header) + 8 * height
    offsets = table_end + np.arange(height, dtype=np.int64) * (8 + line_bytes)
    # Each scanline: y, byte count, then the channels one after another (sorted by name).
    planar = np.ascontiguousarray(np.stack([channels[n] for n in names], axis=1)).astype("<f4")
    path = pathlib.Path(path)
    with open(path, "wb") as f:
        f.write(header)
        f.write(offsets.astype("<u8").tobytes())
        for y in range(height):
            f.write(struct.pack("<ii", y, line_bytes))
            f.write(planar[y].tobytes())
    return path


def write_exr(path, image: np.ndarray, metadata=None) -> None:
    """Write linear RGB `(H, W, 3)` as an uncompressed float32 OpenEXR file (`save_exr`)."""
    image = np.asarray(image, np.float32)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"`image` must have shape (H, W, 3), got {image.shape}.")
    save_exr(path, {"": image}, metadata)


def _read_header(data: bytes, path) -> tuple[dict[str, tuple[str, bytes]], int]:
    """`({name: (type, bytes)}, offset of the line table)` of an OpenEXR file's header."""
    magic, _version = struct.unpack_from("<ii", data, 0)
    if magic != _MAGIC:
        raise ValueError(f"{path} is not an OpenEXR file (bad magic number).")
    pos, attrs = 8, {}
    while data[pos] != 0:
        name_end = data.index(b"\0", pos)
        kind_end = data.index(b"\0", name_end + 1)
        (size,) = struct.unpack_from("<i", data, kind_end + 1)
        start = kind_end + 5
        attrs[data[pos:name_end].decode()] = (
            data[name_end + 1 : kind_end].decode(),
            data[start : start + size],
        )
        pos = start + size
    return attrs, pos + 1


def _read_planes(path) -> tuple[dict[str, np.ndarray], dict[str, str], list[str]]:
    """Every channel as `(H, W)` float32, the string attributes, the channel order."""
    data = pathlib.Path(path).read_bytes()
    attrs, pos = _read_header(data, path)
    if attrs["compression"][1] != b"\0":
        raise ValueError(f"{path} is compressed; read_exr reads only uncompressed files.")
    channels, chlist = [], attrs["channels"][1]
    i = 0
    while chlist[i] != 0:
        end = chlist.index(b"\0", i)
        (pixel_type,) = struct.unpack_from("<i", chlist, end + 1)
        channels.append((chlist[i:end].decode(), _PIXEL_TYPES[pixel_type]))
        i = end + 17
    x0, y0, x1, y1 = struct.unpack("<iiii", attrs["dataWindow"][1])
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
    strings = {k: v.decode() for k, (kind, v) in attrs.items() if kind == "string"}
    return planes, strings, [name for name, _ in channels]


def read_exr(path) -> np.ndarray:
    """Read an uncompressed scanline OpenEXR file into a float32 `(H, W, channels)` array.

    Channels are returned in R, G, B order when those are present, else in the
    file's (alphabetical) order. Other layers: `read_exr_layers`.
    """
    planes, _, order = _read_planes(path)
    names = [c for c in "RGB" if c in planes] or order
    return np.stack([planes[c] for c in names], axis=-1)


def read_exr_layers(path) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Read the layers and string metadata of an uncompressed OpenEXR file (`save_exr`'s).

    **Returns:** `(layers, metadata)`: `{name: (H, W, C) float32}` with the channels of
    each layer in `R, G, B, A` order (or `Y`; others alphabetical), `""` for the default
    layer; and `{key: value}` of the header's `string` attributes.
    """
    planes, strings, order = _read_planes(path)
    grouped: dict[str, dict[str, np.ndarray]] = {}
    for channel in order:
        layer, _, suffix = channel.rpartition(".")
        grouped.setdefault(layer, {})[suffix] = planes[channel]
    rank = {c: k for k, c in enumerate("RGBAY")}
    layers = {
        layer: np.stack([parts[c] for c in sorted(parts, key=lambda c: (rank.get(c, 9), c))], -1)
        for layer, parts in grouped.items()
    }
    return layers, strings


FORMATS = (".exr", ".png")
"""The file suffixes `save` writes."""


def check_output_path(path) -> pathlib.Path:
    """`path` as a `Path` if `save` can write it (by suffix), else `ValueError` (before any
    work: `mcrender render` calls it before rendering)."""
    path = pathlib.Path(path)
    if path.suffix.lower() not in FORMATS:
        raise ValueError(
            f"Cannot write {path}: the extension must be .exr (linear float32) or .png "
            f"(tone-mapped sRGB), not {path.suffix or '(none)'!r}."
        )
    return path


def save(path, image: np.ndarray, exposure: float = 1.0, *, layers=None, metadata=None):
    """Write by extension: `.exr` linear float32, `.png` tone-mapped sRGB.

    **Arguments:**

    - `path`, `image`: the file and the linear RGB `(H, W, 3)` image.
    - `exposure`: the PNG's exposure multiplier.
    - `layers`: extra EXR layers `{name: array}` (`save_exr`); refused for a PNG.
    - `metadata`: `{key: value}` strings, in the EXR header or the PNG's text chunks.

    **Returns:** the path written.
    """
    path = check_output_path(path)
    if path.suffix.lower() == ".exr":
        image = np.asarray(image, np.float32)
        if image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"`image` must have shape (H, W, 3), got {image.shape}.")
        save_exr(path, {"": image, **(layers or {})}, metadata)
    else:
        if layers:
            raise ValueError(f"Cannot write layers {sorted(layers)} to {path}: a PNG has none.")
        write_png(path, image, exposure, metadata)
    return path
