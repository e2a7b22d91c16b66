"""In-memory action-conditioned video sequences, and readers for BAIR pushing and RoboNet.

Alignment used throughout: ``actions[n, i]`` is the action taken between ``frames[n, i]`` and
``frames[n, i + 1]``, so a sequence of T frames carries T - 1 actions. BAIR stores one action per
frame; its last action (taken after the last frame) is dropped. RoboNet already stores T - 1.

Neither reader needs TensorFlow: BAIR's TFRecord framing and ``tf.train.Example`` protobufs are
read by the small wire-format reader below, with CRC32C checks from ``google-crc32c``; RoboNet's
mp4 videos (the file's bytes stored as a uint8 HDF5 dataset) are decoded with PyAV.
"""

from __future__ import annotations

import io
import re
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from itertools import islice
from pathlib import Path

import av
import google_crc32c
import h5py
import numpy as np

from gap.errors import GapError

FRAME_SHAPE = (64, 64, 3)
BAIR_FRAMES = 30
BAIR_ACTION_DIM = 4

Feature = list[bytes] | np.ndarray
"""One ``tf.train.Feature``: a list of bytes, or a float32 / int64 array."""


@dataclass(frozen=True)
class WindowSpec:
    """A training window: ``context`` observed frames followed by ``predict`` frames to predict."""

    context: int
    predict: int

    @property
    def length(self) -> int:
        return self.context + self.predict


BAIR_WINDOW = WindowSpec(context=2, predict=10)
ROBONET_WINDOW = WindowSpec(context=2, predict=20)
ROBONET_TRAIN_FRACTION = 0.8
ROBONET_SPLIT_SEED = 0


@dataclass(frozen=True)
class VideoSequences:
    """N equal-length sequences: uint8 ``frames`` (N, T, 64, 64, 3), float32 ``actions``
    (N, T - 1, A) with action i taken between frames i and i + 1, one id per sequence."""

    frames: np.ndarray
    actions: np.ndarray
    source: str
    ids: tuple[str, ...]

    def __post_init__(self) -> None:
        frames, actions = self.frames, self.actions
        if frames.ndim != 5 or frames.shape[2:] != FRAME_SHAPE or frames.dtype != np.uint8:
            raise GapError(
                f"frames must be uint8 of shape (N, T, 64, 64, 3), "
                f"got {frames.dtype} {frames.shape}"
            )
        n, t = frames.shape[:2]
        if actions.ndim != 3 or actions.shape[:2] != (n, t - 1) or actions.dtype != np.float32:
            raise GapError(
                f"actions must be float32 of shape ({n}, {t - 1}, A) to go with frames of shape "
                f"{frames.shape}, got {actions.dtype} {actions.shape}"
            )
        if len(self.ids) != n:
            raise GapError(f"there are {len(self.ids)} ids for {n} sequences")

    def __len__(self) -> int:
        return self.frames.shape[0]

    def windows(self, spec: WindowSpec, stride: int | None = None) -> VideoSequences:
        """Cut every sequence into windows of ``spec.length`` frames, starting every ``stride``
        frames (default: back to back); ids become ``"{id}@{start}"``."""
        length, total = spec.length, self.frames.shape[1]
        stride = length if stride is None else stride
        if spec.context < 1 or spec.predict < 1 or stride < 1:
            raise GapError(f"a window needs context, predict and stride >= 1, got {spec}, {stride}")
        if length > total:
            raise GapError(f"windows of {length} frames do not fit in sequences of {total} frames")
        starts = range(0, total - length + 1, stride)
        frames = np.stack([self.frames[:, s : s + length] for s in starts], axis=1)
        actions = np.stack([self.actions[:, s : s + length - 1] for s in starts], axis=1)
        return VideoSequences(
            frames=frames.reshape(-1, *frames.shape[2:]),
            actions=actions.reshape(-1, *actions.shape[2:]),
            source=self.source,
            ids=tuple(f"{name}@{s}" for name in self.ids for s in starts),
        )

    def split(self, train_fraction: float, seed: int) -> tuple[VideoSequences, VideoSequences]:
        """Randomly split whole sequences into (train, test), the same for the same data and seed;
        split before cutting windows so that no trajectory lands on both sides."""
        if not 0 < train_fraction < 1:
            raise GapError(f"train_fraction must be between 0 and 1, got {train_fraction}")
        order = np.random.default_rng(seed).permutation(len(self))
        n_train = round(len(self) * train_fraction)
        return self._take(np.sort(order[:n_train])), self._take(np.sort(order[n_train:]))

    def _take(self, indices: np.ndarray) -> VideoSequences:
        return VideoSequences(
            frames=self.frames[indices],
            actions=self.actions[indices],
            source=self.source,
            ids=tuple(self.ids[i] for i in indices),
        )


# --- TFRecord framing ------------------------------------------------------------------------


def _masked_crc(data: bytes) -> int:
    crc = google_crc32c.value(data)
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def read_tfrecords(path: str | Path, check_crc: bool = True) -> Iterator[bytes]:
    """Yield the records of one TFRecord file, checking both masked CRC32Cs of each record."""
    path = Path(path)
    if not path.is_file():
        raise GapError(f"TFRecord file {path} does not exist")
    size = path.stat().st_size
    with path.open("rb") as file:
        while header := file.read(12):
            if len(header) < 12:
                raise GapError(f"{path} is truncated: its last record header is incomplete")
            length, length_crc = struct.unpack("<QI", header)
            if check_crc and _masked_crc(header[:8]) != length_crc:
                raise GapError(f"{path} is corrupted: a record length fails its CRC check")
            if length + 4 > size - file.tell():
                raise GapError(f"{path} is truncated: its last record is incomplete")
            data = file.read(length)
            (data_crc,) = struct.unpack("<I", file.read(4))
            if check_crc and _masked_crc(data) != data_crc:
                raise GapError(f"{path} is corrupted: a record's data fails its CRC check")
            yield data


# --- tf.train.Example protobuf wire format ----------------------------------------------------


class _MalformedError(Exception):
    """Bad protobuf bytes; turned into a GapError by ``parse_example``."""


_FIXED_SIZES = {1: 8, 5: 4}


def _varint(buf: memoryview, pos: int) -> tuple[int, int]:
    result = shift = 0
    while pos < len(buf) and shift < 64:
        byte = buf[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if byte < 0x80:
            return result, pos
        shift += 7
    raise _MalformedError


def _fields(buf: memoryview) -> Iterator[tuple[int, int, int | memoryview]]:
    """Yield (field number, wire type, value) of a message: an int for varints, else raw bytes."""
    pos = 0
    while pos < len(buf):
        key, pos = _varint(buf, pos)
        wire = key & 7
        if wire == 0:
            value, pos = _varint(buf, pos)
            yield key >> 3, wire, value
            continue
        if wire == 2:
            size, pos = _varint(buf, pos)
        elif wire in _FIXED_SIZES:
            size = _FIXED_SIZES[wire]
        else:
            raise _MalformedError
        if pos + size > len(buf):
            raise _MalformedError
        yield key >> 3, wire, buf[pos : pos + size]
        pos += size


def _submessages(buf: memoryview, number: int) -> Iterator[memoryview]:
    for field, wire, value in _fields(buf):
        if field == number and wire == 2:
            yield value


def _float_list(buf: memoryview) -> np.ndarray:
    parts = [v for field, wire, v in _fields(buf) if field == 1 and wire in (2, 5)]
    if any(len(part) % 4 for part in parts):
        raise _MalformedError
    return np.frombuffer(b"".join(parts), dtype="<f4").astype(np.float32)


def _int64_list(buf: memoryview) -> np.ndarray:
    values: list[int] = []
    for field, wire, value in _fields(buf):
        if field == 1 and wire == 0:
            values.append(value)
        elif field == 1 and wire == 2:
            pos = 0
            while pos < len(value):
                item, pos = _varint(value, pos)
                values.append(item)
    return np.array([v - (1 << 64) if v >= 1 << 63 else v for v in values], dtype=np.int64)


def _feature(buf: memoryview) -> Feature:
    for field, wire, value in _fields(buf):
        if wire != 2:
            continue
        if field == 1:
            return [bytes(item) for item in _submessages(value, 1)]
        if field == 2:
            return _float_list(value)
        if field == 3:
            return _int64_list(value)
    return []


def _map_entry(buf: memoryview) -> tuple[str, Feature]:
    key, value = b"", memoryview(b"")
    for field, wire, item in _fields(buf):
        if field == 1 and wire == 2:
            key = bytes(item)
        elif field == 2 and wire == 2:
            value = item
    return key.decode("utf-8", errors="replace"), _feature(value)


def parse_example(record: bytes) -> dict[str, Feature]:
    """Parse a serialized ``tf.train.Example`` into {feature name: bytes list or array}."""
    try:
        return dict(
            _map_entry(entry)
            for features in _submessages(memoryview(record), 1)
            for entry in _submessages(features, 1)
        )
    except _MalformedError:
        raise GapError("a record is not a valid tf.train.Example protobuf") from None


# --- BAIR ---------------------------------------------------------------------------------------


def _natural_key(path: Path) -> list[str | int]:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


def bair_files(root: str | Path, split: str = "train") -> list[Path]:
    """The TFRecord files of a BAIR split, found under ``root/{split}`` or
    ``root/softmotion30_44k/{split}``, in natural order (traj_256 after traj_0)."""
    root = Path(root)
    if not root.exists():
        raise GapError(f"BAIR data path {root} does not exist")
    folders = [root / split, root / "softmotion30_44k" / split]
    for folder in folders:
        files = sorted(folder.glob("*.tfrecords"), key=_natural_key)
        if files:
            return files
    raise GapError(f"no .tfrecords files in {' or '.join(map(str, folders))}")


def _bytes_value(features: dict[str, Feature], key: str) -> bytes:
    value = features.get(key)
    if value is None:
        raise GapError(f"feature {key!r} is missing")
    if not isinstance(value, list) or len(value) != 1:
        raise GapError(f"feature {key!r} is not a single bytes value")
    return value[0]


def _float_value(features: dict[str, Feature], key: str, size: int) -> np.ndarray:
    value = features.get(key)
    if value is None:
        raise GapError(f"feature {key!r} is missing")
    if not isinstance(value, np.ndarray) or value.dtype != np.float32 or value.shape != (size,):
        raise GapError(f"feature {key!r} is not a list of {size} floats")
    return value


def bair_sequence(
    features: dict[str, Feature], n_frames: int = BAIR_FRAMES
) -> tuple[np.ndarray, np.ndarray]:
    """Frames (T, 64, 64, 3) from ``{i}/image_aux1/encoded`` (raw bytes) and the T - 1 actions
    from ``{i}/action`` of one BAIR Example."""
    frames = np.empty((n_frames, *FRAME_SHAPE), dtype=np.uint8)
    actions = np.empty((n_frames, BAIR_ACTION_DIM), dtype=np.float32)
    for i in range(n_frames):
        key = f"{i}/image_aux1/encoded"
        image = _bytes_value(features, key)
        if len(image) != frames[i].nbytes:
            raise GapError(
                f"feature {key!r} holds {len(image)} bytes, not a raw 64x64x3 image "
                f"({frames[i].nbytes} bytes)"
            )
        frames[i] = np.frombuffer(image, dtype=np.uint8).reshape(FRAME_SHAPE)
        actions[i] = _float_value(features, f"{i}/action", BAIR_ACTION_DIM)
    return frames, actions[:-1]


def _iter_bair(
    files: list[Path], n_frames: int, check_crc: bool
) -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
    for path in files:
        for index, record in enumerate(read_tfrecords(path, check_crc)):
            name = f"{path.name}#{index}"
            try:
                frames, actions = bair_sequence(parse_example(record), n_frames)
            except GapError as error:
                raise GapError(f"{path}, record {index}: {error}") from None
            yield name, frames, actions


def read_bair(
    root: str | Path,
    split: str = "train",
    max_sequences: int | None = None,
    n_frames: int = BAIR_FRAMES,
    check_crc: bool = True,
) -> VideoSequences:
    """Read BAIR pushing sequences (``softmotion30_44k``) of one split: the split is the folder.
    Ids are ``"{file name}#{record index}"``."""
    items = list(islice(_iter_bair(bair_files(root, split), n_frames, check_crc), max_sequences))
    if not items:
        raise GapError(f"the BAIR {split} files under {root} hold no records")
    names, frames, actions = zip(*items, strict=True)
    return VideoSequences(np.stack(frames), np.stack(actions), f"bair/{split}", names)


# --- RoboNet ------------------------------------------------------------------------------------


def decode_mp4(data: bytes) -> np.ndarray:
    """Decode an mp4 held in memory into uint8 RGB frames (T, 64, 64, 3), area-resized."""
    height, width, _ = FRAME_SHAPE
    try:
        with av.open(io.BytesIO(data), format="mp4") as container:
            if not container.streams.video:
                raise GapError("the mp4 holds no video stream")
            frames = [
                frame.to_ndarray(format="rgb24", width=width, height=height, interpolation="AREA")
                for frame in container.decode(video=0)
            ]
    except av.error.FFmpegError as error:
        raise GapError(f"the mp4 video cannot be decoded ({error})") from None
    if not frames:
        raise GapError("the mp4 video holds no frames")
    return np.stack(frames)


def _text(value: object) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def _dataset(file: h5py.File, name: str) -> h5py.Dataset:
    if not isinstance(file.get(name), h5py.Dataset):
        raise GapError(f"no dataset {name!r}")
    return file[name]


def _read_robonet_file(
    file: h5py.File, camera: int, robot: str | None, action_dim: int | None
) -> tuple[np.ndarray, np.ndarray] | None:
    group = file.get("metadata")
    found = group.attrs.get("robot") if isinstance(group, h5py.Group) else None
    if robot is not None and found is not None and _text(found).lower() != robot.lower():
        return None
    actions = np.asarray(_dataset(file, "policy/actions")[()], dtype=np.float32)
    if actions.ndim != 2:
        raise GapError(f"policy/actions has shape {actions.shape}, not (T - 1, A)")
    if action_dim is not None and actions.shape[1] != action_dim:
        return None
    video = _dataset(file, f"env/cam{camera}_video/frames")
    frames = decode_mp4(video[()].tobytes())
    if _text(video.attrs.get("image_format", "RGB")).upper() == "BGR":
        frames = np.ascontiguousarray(frames[..., ::-1])
    n = min(len(frames), len(actions) + 1)
    return frames[:n], actions[: n - 1]


def robonet_trajectory(
    path: str | Path, camera: int = 0, robot: str | None = "sawyer", action_dim: int | None = 4
) -> tuple[np.ndarray, np.ndarray] | None:
    """Frames (T, 64, 64, 3) of camera ``camera`` and the T - 1 actions of one RoboNet HDF5
    trajectory; None when its ``metadata`` ``robot`` attribute (if any) is not ``robot``, or its
    actions are not ``action_dim``-dimensional (either filter is off when None)."""
    path = Path(path)
    try:
        with h5py.File(path, "r") as file:
            return _read_robonet_file(file, camera, robot, action_dim)
    except OSError as error:
        raise GapError(f"{path} is not a readable HDF5 file ({error})") from None
    except GapError as error:
        raise GapError(f"{path}: {error}") from None


def robonet_files(root: str | Path) -> list[Path]:
    """The ``*.hdf5`` trajectory files of a RoboNet folder, in natural order."""
    root = Path(root)
    if not root.is_dir():
        raise GapError(f"RoboNet data folder {root} does not exist")
    files = sorted(root.glob("*.hdf5"), key=_natural_key)
    if not files:
        raise GapError(f"no .hdf5 files in {root}")
    return files


def read_robonet(
    root: str | Path,
    camera: int = 0,
    robot: str | None = "sawyer",
    action_dim: int | None = 4,
    max_trajectories: int | None = None,
) -> VideoSequences:
    """Read RoboNet trajectories from a folder of HDF5 files (filtered as in
    ``robonet_trajectory``), cut to the shortest kept length; ids are the file names.
    Split them with ``split(ROBONET_TRAIN_FRACTION, ROBONET_SPLIT_SEED)``."""
    files = robonet_files(root)
    kept: list[tuple[str, np.ndarray, np.ndarray]] = []
    for path in files:
        if max_trajectories is not None and len(kept) >= max_trajectories:
            break
        trajectory = robonet_trajectory(path, camera, robot, action_dim)
        if trajectory is not None:
            kept.append((path.name, *trajectory))
    if not kept:
        raise GapError(
            f"none of the {len(files)} files in {root} is a {robot or 'any'}-robot trajectory "
            f"with {action_dim or 'any'}-dimensional actions"
        )
    sizes = sorted({actions.shape[1] for _, _, actions in kept})
    if len(sizes) > 1:
        raise GapError(f"the trajectories in {root} mix action sizes {sizes}; pick one action_dim")
    length = min(len(frames) for _, frames, _ in kept)
    names = tuple(name for name, _, _ in kept)
    frames = np.stack([f[:length] for _, f, _ in kept])
    actions = np.stack([a[: length - 1] for _, _, a in kept])
    return VideoSequences(frames, actions, f"robonet/cam{camera}", names)
