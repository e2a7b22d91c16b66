"""The BAIR and RoboNet readers, on small real files written here in each data set's format.

BAIR records are serialized by the real protobuf library (from a descriptor of TensorFlow's
``tf.train.Example``) and framed as TFRecords with masked CRC32Cs; RoboNet trajectories hold a
real mp4 encoded by FFmpeg (through PyAV) as a uint8 HDF5 dataset, as RoboNet stores them.
"""

from __future__ import annotations

import io
import struct
from pathlib import Path

import av
import google_crc32c
import h5py
import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from gap.errors import GapError
from gap.video.datasets import (
    BAIR_WINDOW,
    ROBONET_SPLIT_SEED,
    ROBONET_TRAIN_FRACTION,
    ROBONET_WINDOW,
    VideoSequences,
    WindowSpec,
    decode_mp4,
    parse_example,
    read_bair,
    read_robonet,
    read_tfrecords,
)

# --- tf.train.Example through the real protobuf library ------------------------------------------


def _example_class() -> type:
    """tf.train.Example built from a descriptor equal to TensorFlow's example/feature.proto."""
    f = descriptor_pb2.FieldDescriptorProto
    proto = descriptor_pb2.FileDescriptorProto(
        name="gap_test_example.proto", package="gaptest", syntax="proto3"
    )

    def message(name, fields, parent=None):
        msg = (parent.nested_type if parent else proto.message_type).add(name=name)
        for field_name, number, kind, label, type_name in fields:
            field = msg.field.add(name=field_name, number=number, type=kind, label=label)
            if type_name:
                field.type_name = type_name
        return msg

    rep, opt = f.LABEL_REPEATED, f.LABEL_OPTIONAL
    message("BytesList", [("value", 1, f.TYPE_BYTES, rep, "")])
    message("FloatList", [("value", 1, f.TYPE_FLOAT, rep, "")])
    message("Int64List", [("value", 1, f.TYPE_INT64, rep, "")])
    feature = message(
        "Feature",
        [
            ("bytes_list", 1, f.TYPE_MESSAGE, opt, ".gaptest.BytesList"),
            ("float_list", 2, f.TYPE_MESSAGE, opt, ".gaptest.FloatList"),
            ("int64_list", 3, f.TYPE_MESSAGE, opt, ".gaptest.Int64List"),
        ],
    )
    feature.oneof_decl.add(name="kind")
    for field in feature.field:
        field.oneof_index = 0
    features = message(
        "Features", [("feature", 1, f.TYPE_MESSAGE, rep, ".gaptest.Features.FeatureEntry")]
    )
    entry = message(
        "FeatureEntry",
        [
            ("key", 1, f.TYPE_STRING, opt, ""),
            ("value", 2, f.TYPE_MESSAGE, opt, ".gaptest.Feature"),
        ],
        parent=features,
    )
    entry.options.map_entry = True
    message("Example", [("features", 1, f.TYPE_MESSAGE, opt, ".gaptest.Features")])
    pool = descriptor_pool.DescriptorPool()
    pool.Add(proto)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("gaptest.Example"))


Example = _example_class()


def _serialize(features: dict[str, bytes | list[float] | list[int]]) -> bytes:
    example = Example()
    for key, value in features.items():
        feature = example.features.feature[key]
        if isinstance(value, bytes):
            feature.bytes_list.value.append(value)
        elif all(isinstance(v, int) for v in value):
            feature.int64_list.value.extend(value)
        else:
            feature.float_list.value.extend(value)
    return example.SerializeToString()


def _masked(data: bytes) -> int:
    crc = google_crc32c.value(data)
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def _write_tfrecord(path: Path, records: list[bytes]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as file:
        for data in records:
            length = struct.pack("<Q", len(data))
            file.write(length + struct.pack("<I", _masked(length)))
            file.write(data + struct.pack("<I", _masked(data)))
    return path


# --- BAIR ----------------------------------------------------------------------------------------


def _bair_content(seed: int, n_frames: int = 30) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    frames = rng.integers(0, 256, size=(n_frames, 64, 64, 3), dtype=np.uint8)
    actions = (seed * 1000 + np.arange(n_frames * 4).reshape(n_frames, 4) / 8).astype(np.float32)
    return frames, actions


def _bair_record(seed: int, n_frames: int = 30, drop: str = "", image_bytes: int = 0) -> bytes:
    frames, actions = _bair_content(seed, n_frames)
    features: dict[str, bytes | list[float] | list[int]] = {}
    for i in range(n_frames):
        image = frames[i].tobytes()
        features[f"{i}/image_aux1/encoded"] = image[:image_bytes] if image_bytes else image
        features[f"{i}/image_main/encoded"] = frames[n_frames - 1 - i].tobytes()
        features[f"{i}/action"] = actions[i].tolist()
        features[f"{i}/endeffector_pos"] = [0.5, -0.25, float(i)]
    features.pop(drop, None)
    return _serialize(features)


@pytest.fixture(scope="module")
def bair_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("bair") / "softmotion30_44k"
    _write_tfrecord(root / "train" / "traj_0_to_1.tfrecords", [_bair_record(0), _bair_record(1)])
    _write_tfrecord(root / "train" / "traj_256_to_256.tfrecords", [_bair_record(2)])
    _write_tfrecord(root / "test" / "traj_0_to_0.tfrecords", [_bair_record(7)])
    return root


def test_parse_example_reads_every_feature_kind():
    record = _serialize({"img": b"\x00\xffabc", "pos": [0.5, -2.0, 3.25], "count": [7, -3]})
    features = parse_example(record)
    assert features["img"] == [b"\x00\xffabc"]
    np.testing.assert_array_equal(features["pos"], np.array([0.5, -2.0, 3.25], np.float32))
    np.testing.assert_array_equal(features["count"], [7, -3])


def test_bair_frames_pixels_and_action_alignment(bair_root):
    data = read_bair(bair_root.parent, "train")  # the parent of softmotion30_44k works too
    assert data.source == "bair/train"
    names = ("traj_0_to_1.tfrecords#0", "traj_0_to_1.tfrecords#1", "traj_256_to_256.tfrecords#0")
    assert data.ids == names  # natural file order: traj_256 after traj_0
    assert data.frames.shape == (3, 30, 64, 64, 3) and data.frames.dtype == np.uint8
    assert data.actions.shape == (3, 29, 4) and data.actions.dtype == np.float32
    for n, seed in enumerate([0, 1, 2]):
        frames, actions = _bair_content(seed)
        np.testing.assert_array_equal(data.frames[n], frames)  # aux1 camera, in frame order
        np.testing.assert_array_equal(data.actions[n], actions[:-1])  # action i: frame i -> i+1
    test = read_bair(bair_root, "test")
    np.testing.assert_array_equal(test.frames[0], _bair_content(7)[0])


def test_bair_paper_windows_and_limit(bair_root):
    data = read_bair(bair_root, "train", max_sequences=2)
    assert len(data) == 2
    windows = data.windows(BAIR_WINDOW)
    assert windows.frames.shape == (4, 12, 64, 64, 3) and windows.actions.shape == (4, 11, 4)
    assert windows.ids[1] == "traj_0_to_1.tfrecords#0@12"
    np.testing.assert_array_equal(windows.frames[1], data.frames[0, 12:24])
    np.testing.assert_array_equal(windows.actions[1], data.actions[0, 12:23])
    overlapping = data.windows(BAIR_WINDOW, stride=9)
    assert len(overlapping) == 2 * 3  # starts 0, 9, 18
    np.testing.assert_array_equal(overlapping.actions[5], data.actions[1, 18:29])


def _corrupt(path: Path, offset: int) -> None:
    raw = bytearray(path.read_bytes())
    raw[offset] ^= 0x01
    path.write_bytes(bytes(raw))


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        ("data_crc", "fails its CRC"),
        ("length_crc", "fails its CRC"),
        ("truncated", "truncated"),
        ("truncated_header", "truncated"),
    ],
)
def test_bair_corrupted_records_raise(tmp_path, damage, message):
    path = _write_tfrecord(tmp_path / "train" / "t.tfrecords", [_bair_record(0, n_frames=3)])
    size = path.stat().st_size
    if damage == "data_crc":
        _corrupt(path, 12 + 500)
    elif damage == "length_crc":
        _corrupt(path, 2)
    elif damage == "truncated":
        path.write_bytes(path.read_bytes()[: size - 10])
    else:
        path.write_bytes(path.read_bytes() + b"\x05\x00\x00")
    with pytest.raises(GapError, match=message):
        read_bair(tmp_path, "train", n_frames=3)


def test_tfrecord_crc_check_can_be_skipped(tmp_path):
    path = _write_tfrecord(tmp_path / "t.tfrecords", [b"hello", b"world"])
    _corrupt(path, 12)  # first data byte
    assert list(read_tfrecords(path, check_crc=False)) == [b"iello", b"world"]
    with pytest.raises(GapError, match="CRC"):
        list(read_tfrecords(path))
    with pytest.raises(GapError, match="does not exist"):
        list(read_tfrecords(tmp_path / "missing.tfrecords"))


@pytest.mark.parametrize(
    ("record", "message"),
    [
        (lambda: _bair_record(0, n_frames=3, drop="1/action"), "'1/action' is missing"),
        (lambda: _bair_record(0, n_frames=3, drop="2/image_aux1/encoded"), "is missing"),
        (lambda: _bair_record(0, n_frames=3, image_bytes=64 * 64), "not a raw 64x64x3"),
        (lambda: b"\x0a\x05ab", "not a valid tf.train.Example"),
    ],
)
def test_bair_bad_records_raise(tmp_path, record, message):
    _write_tfrecord(tmp_path / "train" / "t.tfrecords", [record()])
    with pytest.raises(GapError, match=message):
        read_bair(tmp_path, "train", n_frames=3)


def test_bair_missing_paths_raise(tmp_path):
    with pytest.raises(GapError, match="does not exist"):
        read_bair(tmp_path / "nowhere")
    (tmp_path / "train").mkdir()
    (tmp_path / "train" / "notes.txt").write_text("no records here")
    with pytest.raises(GapError, match="no .tfrecords files"):
        read_bair(tmp_path, "train")


# --- RoboNet -------------------------------------------------------------------------------------

COLOURS = [(220, 30, 30), (30, 200, 40), (40, 50, 210), (230, 220, 40), (30, 200, 210)]


def _solid(colours: list[tuple[int, int, int]], height: int = 48, width: int = 64) -> np.ndarray:
    images = np.empty((len(colours), height, width, 3), np.uint8)
    images[:] = np.array(colours, np.uint8)[:, None, None]
    return images


def _mp4(colours: list[tuple[int, int, int]]) -> bytes:
    return _encode(_solid(colours))


def _encode(images: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    with av.open(buffer, mode="w", format="mp4") as container:
        stream = container.add_stream("libx264", rate=10)
        stream.height, stream.width = images.shape[1:3]
        stream.pix_fmt = "yuv420p"
        for image in images:
            frame = av.VideoFrame.from_ndarray(image, format="rgb24")
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return buffer.getvalue()


def _write_robonet(
    path: Path,
    colours: list[tuple[int, int, int]] = COLOURS,
    robot: str | None = "sawyer",
    action_dim: int = 4,
    cameras: int = 1,
    image_format: str = "RGB",
    video: bytes | None = None,
) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    steps = len(colours)
    with h5py.File(path, "w") as file:
        file.create_dataset("file_version", data="0.1.0")
        env = file.create_group("env")
        env.attrs["n_cams"], env.attrs["cam_encoding"] = cameras, "mp4"
        for camera in range(cameras):
            shown = colours[camera:] + colours[:camera]  # camera k starts at colour k
            raw = np.frombuffer(video if video is not None else _mp4(shown), dtype=np.uint8)
            frames = env.create_dataset(f"cam{camera}_video/frames", data=raw)
            frames.attrs["shape"], frames.attrs["T"] = (48, 64, 3), steps
            frames.attrs["image_format"] = image_format
        env.create_dataset("state", data=np.zeros((steps, 5)))
        actions = np.arange((steps - 1) * action_dim).reshape(steps - 1, action_dim)
        file.create_dataset("policy/actions", data=actions.astype(np.float64))
        metadata = file.create_group("metadata")
        if robot is not None:
            metadata.attrs["robot"] = robot
    return path


def test_decode_mp4_keeps_the_picture_layout():
    images = np.zeros((3, 48, 96, 3), np.uint8)  # a white 12x24 block moving right and down
    for t in range(3):
        images[t, 12 * t : 12 * t + 12, 24 * t : 24 * t + 24] = 255
    frames = decode_mp4(_encode(images))
    assert frames.shape == (3, 64, 64, 3) and frames.dtype == np.uint8
    for t in range(3):
        rows, cols = np.nonzero(frames[t, ..., 0] > 128)
        expected = (64 / 48 * (12 * t + 6), 64 / 96 * (24 * t + 12))
        np.testing.assert_allclose((rows.mean(), cols.mean()), expected, atol=1.5)


def _mean_colours(frames: np.ndarray) -> np.ndarray:
    return frames.reshape(len(frames), -1, 3).mean(axis=1)


def test_robonet_decodes_resizes_and_filters(tmp_path):
    _write_robonet(tmp_path / "berkeley_sawyer_traj1.hdf5", cameras=2)
    _write_robonet(tmp_path / "penn_baxter_traj2.hdf5", robot="baxter")
    _write_robonet(tmp_path / "sawyer_autograsp_traj3.hdf5", action_dim=5)
    _write_robonet(tmp_path / "sawyer_bgr_traj4.hdf5", colours=COLOURS[:4], image_format="BGR")
    data = read_robonet(tmp_path)
    assert data.source == "robonet/cam0"
    assert data.ids == ("berkeley_sawyer_traj1.hdf5", "sawyer_bgr_traj4.hdf5")
    assert data.frames.shape == (2, 4, 64, 64, 3)  # 48x64 resized; cut to the shortest (4)
    assert data.actions.shape == (2, 3, 4)
    np.testing.assert_allclose(_mean_colours(data.frames[0]), COLOURS[:4], atol=8)
    np.testing.assert_allclose(
        _mean_colours(data.frames[1]), np.array(COLOURS[:4])[:, ::-1], atol=8
    )
    np.testing.assert_array_equal(data.actions[0], np.arange(12).reshape(3, 4))
    side = read_robonet(tmp_path, camera=1, max_trajectories=1)
    assert side.source == "robonet/cam1" and side.frames.shape == (1, 5, 64, 64, 3)
    np.testing.assert_allclose(_mean_colours(side.frames[0]), COLOURS[1:] + COLOURS[:1], atol=8)
    any_robot = read_robonet(tmp_path, robot=None)
    assert any_robot.ids[1] == "penn_baxter_traj2.hdf5"
    with pytest.raises(GapError, match=r"mix action sizes \[4, 5\]"):
        read_robonet(tmp_path, action_dim=None)


def test_robonet_split_is_deterministic_and_disjoint(tmp_path):
    colours = COLOURS[:3]
    for i in range(10):
        _write_robonet(tmp_path / f"traj{i}.hdf5", colours=colours)
    data = read_robonet(tmp_path)
    train, test = data.split(ROBONET_TRAIN_FRACTION, ROBONET_SPLIT_SEED)
    assert (len(train), len(test)) == (8, 2)
    assert set(train.ids).isdisjoint(test.ids) and set(train.ids) | set(test.ids) == set(data.ids)
    again = read_robonet(tmp_path).split(ROBONET_TRAIN_FRACTION, ROBONET_SPLIT_SEED)
    assert again[0].ids == train.ids and again[1].ids == test.ids
    np.testing.assert_array_equal(again[1].frames, test.frames)
    other = {data.split(0.8, seed)[1].ids for seed in range(5)}
    assert len(other) > 1  # the seed matters
    with pytest.raises(GapError, match="do not fit"):
        data.windows(ROBONET_WINDOW)  # 3 frames cannot hold 2 + 20


def test_robonet_bad_inputs_raise(tmp_path):
    with pytest.raises(GapError, match="does not exist"):
        read_robonet(tmp_path / "nowhere")
    with pytest.raises(GapError, match="no .hdf5 files"):
        read_robonet(tmp_path)
    _write_robonet(tmp_path / "a.hdf5")
    with pytest.raises(GapError, match="no dataset 'env/cam3_video/frames'"):
        read_robonet(tmp_path, camera=3)
    with pytest.raises(GapError, match="none of the 1 files"):
        read_robonet(tmp_path, robot="franka")
    _write_robonet(tmp_path / "b.hdf5", video=_mp4(COLOURS)[:300])
    with pytest.raises(GapError, match=r"b\.hdf5.*cannot be decoded"):
        read_robonet(tmp_path)
    (tmp_path / "b.hdf5").write_bytes(b"not an hdf5 file")
    with pytest.raises(GapError, match="not a readable HDF5 file"):
        read_robonet(tmp_path)


def test_sequences_reject_wrong_shapes():
    frames = np.zeros((2, 5, 64, 64, 3), np.uint8)
    actions = np.zeros((2, 4, 4), np.float32)
    VideoSequences(frames, actions, "ok", ("a", "b"))
    with pytest.raises(GapError, match="64, 64, 3"):
        VideoSequences(np.zeros((2, 5, 48, 64, 3), np.uint8), actions, "x", ("a", "b"))
    with pytest.raises(GapError, match="actions must be"):
        VideoSequences(frames, np.zeros((2, 5, 4), np.float32), "x", ("a", "b"))
    with pytest.raises(GapError, match="between 0 and 1"):
        VideoSequences(frames, actions, "x", ("a", "b")).split(1.0, seed=0)
    with pytest.raises(GapError, match=">= 1"):
        VideoSequences(frames, actions, "x", ("a", "b")).windows(WindowSpec(0, 3))
