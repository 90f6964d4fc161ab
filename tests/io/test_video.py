"""Camera frames: VFR videos (write_video round trip), rotation, image folders, bag topics."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from freecap_graph.io.errors import InputError
from freecap_graph.io.video import open_camera_frames, read_timestamps_csv, write_video

W, H = 64, 48
# mean absolute difference allowed after H.264 (crf 23 on flat blocks is far below this)
CODEC_TOL = 6.0


def _image(i: int, w: int = W, h: int = H) -> np.ndarray:
    """A BGR image that differs per index: a bar whose width and colour grow with i."""
    img = np.full((h, w, 3), 30, np.uint8)
    img[:, : 8 * (i + 1)] = (40 * (i % 6), 200, 255 - 20 * (i % 12))
    return img


def _close(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and float(np.abs(a.astype(int) - b.astype(int)).mean()) < CODEC_TOL


# ------------------------------------------------------------------------------ videos

def test_vfr_video_reads_back_its_pts_and_images(tmp_path):
    stamps = np.array([0.0, 0.033, 0.1])
    images = [_image(i) for i in range(3)]
    path = write_video(tmp_path / "v.mp4", images, stamps)
    cam = open_camera_frames("v.mp4", base=tmp_path)
    np.testing.assert_allclose(cam.timestamps_s, stamps, atol=1e-4)
    assert (cam.width_px, cam.height_px, cam.rotation_deg) == (W, H, 0)
    assert cam.time_source == "container PTS" and cam.source == str(path)
    got = list(cam.frames())
    assert [i for i, _ in got] == [0, 1, 2]
    for (_, img), want in zip(got, images):
        assert img.dtype == np.uint8 and _close(img, want)
    # the images are told apart: frame 0 is not close to frame 2
    assert not _close(got[0][1], images[2])


@pytest.mark.parametrize("suffix", [".mov", ".mkv"])
def test_other_containers_keep_the_frame_times(tmp_path, suffix):
    stamps = np.array([1.0, 1.04, 1.2, 1.21])  # ms-exact: Matroska stores 1 ms
    write_video(tmp_path / f"v{suffix}", [_image(i) for i in range(4)], stamps)
    cam = open_camera_frames(tmp_path / f"v{suffix}")
    np.testing.assert_allclose(cam.timestamps_s, stamps, atol=1e-4)
    assert cam.num_frames == 4


@pytest.mark.parametrize("suffix", [".mp4", ".mov"])
def test_a_late_sub_millisecond_start_is_kept(tmp_path, suffix):
    """A recording's stamps are clock times: the first one is neither 0 nor on a 1 ms grid
    (MP4's edit list would round it to the movie timescale)."""
    t = 99.899226 + np.arange(4) / 30.0
    img = np.full((16, 16, 3), 90, np.uint8)
    write_video(tmp_path / f"v{suffix}", (img for _ in t), t)
    np.testing.assert_allclose(open_camera_frames(tmp_path / f"v{suffix}").timestamps_s, t,
                               atol=1e-5)


def test_frames_from_the_middle_seek_to_the_right_frames(tmp_path):
    n = 40
    stamps = np.cumsum(np.where(np.arange(n) % 3 == 0, 0.05, 0.02))
    images = [_image(i) for i in range(n)]
    write_video(tmp_path / "v.mp4", images, stamps)
    cam = open_camera_frames(tmp_path / "v.mp4")
    got = list(cam.frames(31, 34))
    assert [i for i, _ in got] == [31, 32, 33]
    for i, img in got:
        assert _close(img, images[i])
        assert not _close(img, images[i - 1])
    assert list(cam.frames(5, 5)) == []


@pytest.mark.parametrize("rotation", [90, 180, 270])
def test_rotated_video_comes_back_upright(tmp_path, rotation):
    stored = np.zeros((H, W, 3), np.uint8)
    stored[:16, :16] = 255  # a white block at the stored image's top-left
    write_video(tmp_path / "r.mp4", [stored, stored], [0.0, 0.5], rotation_deg=rotation)
    cam = open_camera_frames(tmp_path / "r.mp4")
    assert cam.rotation_deg == rotation
    want_wh = (H, W) if rotation in (90, 270) else (W, H)
    assert (cam.width_px, cam.height_px) == want_wh
    _, img = next(cam.frames())
    assert img.shape == (cam.height_px, cam.width_px, 3)
    # clockwise 90: top-left goes to top-right; 180: bottom-right; 270: bottom-left
    corner = {90: img[:8, -8:], 180: img[-8:, -8:], 270: img[-8:, :8]}[rotation]
    assert corner.mean() > 200 and img[:8, :8].mean() < 50


def test_a_csv_overrides_the_container_times(tmp_path):
    write_video(tmp_path / "v.mp4", [_image(i) for i in range(3)], [0.0, 0.1, 0.2])
    (tmp_path / "t.csv").write_text("timestamp\n10.0\n10.05\n10.2\n")
    cam = open_camera_frames(tmp_path / "v.mp4", timestamps="csv:t.csv", base=tmp_path)
    np.testing.assert_allclose(cam.timestamps_s, [10.0, 10.05, 10.2])
    assert cam.time_source.startswith("csv:")
    (tmp_path / "short.csv").write_text("10.0\n10.05\n")
    with pytest.raises(InputError, match="short.csv: timestamps: 2 rows for 3 frames"):
        open_camera_frames(tmp_path / "v.mp4", timestamps="csv:short.csv", base=tmp_path)


def test_unreadable_videos_are_input_errors(tmp_path):
    rng = np.random.default_rng(0)
    (tmp_path / "noise.mp4").write_bytes(rng.integers(0, 256, 4000, dtype=np.uint8).tobytes())
    with pytest.raises(InputError, match=r"noise\.mp4: source: cannot open video"):
        open_camera_frames(tmp_path / "noise.mp4")
    write_video(tmp_path / "ok.mp4", [_image(i) for i in range(3)], [0, 0.1, 0.2])
    data = (tmp_path / "ok.mp4").read_bytes()
    (tmp_path / "cut.mp4").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"cut\.mp4: "):
        cam = open_camera_frames(tmp_path / "cut.mp4")
        list(cam.frames())
    with pytest.raises(InputError, match=r"gone\.mp4: source: file not found"):
        open_camera_frames(tmp_path / "gone.mp4")
    (tmp_path / "v.avi").write_bytes(b"x")
    with pytest.raises(InputError, match=r"v\.avi: source: unknown camera source"):
        open_camera_frames(tmp_path / "v.avi")
    with pytest.raises(InputError, match=r"ok\.mp4: timestamps: unknown value 'filename'"):
        open_camera_frames(tmp_path / "ok.mp4", timestamps="filename")


def test_write_video_refuses_bad_frames_and_times(tmp_path):
    with pytest.raises(ValueError, match="even"):
        write_video(tmp_path / "a.mp4", [np.zeros((9, 10, 3), np.uint8)], [0.0])
    with pytest.raises(ValueError, match="strictly increase"):
        write_video(tmp_path / "a.mp4", [_image(0)] * 2, [0.1, 0.1])
    with pytest.raises(ValueError, match="2 frames for 3 timestamps"):
        write_video(tmp_path / "a.mp4", [_image(0)] * 2, [0.0, 0.1, 0.2])
    assert not list(tmp_path.iterdir())  # nothing half-written is left


# ------------------------------------------------------------------------ image folders

def _folder(tmp_path, names, ext=".png"):
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i, name in enumerate(names):
        cv2.imwrite(str(folder / f"{name}{ext}"), _image(i))
    return folder


def test_image_folder_with_csv_in_file_order(tmp_path):
    folder = _folder(tmp_path, ["frame_2", "frame_10", "frame_1"])  # natural order 1, 2, 10
    (tmp_path / "t.csv").write_text("t\n0.5\n0.6\n0.75\n")
    cam = open_camera_frames("imgs", timestamps="csv:t.csv", base=tmp_path)
    np.testing.assert_allclose(cam.timestamps_s, [0.5, 0.6, 0.75])
    assert (cam.width_px, cam.height_px, cam.rotation_deg) == (W, H, 0)
    frames = dict(cam.frames())
    # frame_1 was written third (image 2), frame_2 first (image 0), frame_10 second
    for i, k in enumerate([2, 0, 1]):
        np.testing.assert_array_equal(frames[i], _image(k))
    assert cam.source == str(folder)


def test_image_folder_with_named_rows(tmp_path):
    _folder(tmp_path, ["a", "b"], ext=".jpg")
    (tmp_path / "t.csv").write_text("name,timestamp\nb.jpg,2.0\na,1.5\n")
    cam = open_camera_frames(tmp_path / "imgs", timestamps=f"csv:{tmp_path / 't.csv'}")
    np.testing.assert_allclose(cam.timestamps_s, [1.5, 2.0])
    (tmp_path / "t2.csv").write_text("name,timestamp\nb.jpg,2.0\n")
    with pytest.raises(InputError, match=r"t2\.csv: name: no row for the frame 'a\.jpg'"):
        open_camera_frames(tmp_path / "imgs", timestamps="csv:t2.csv", base=tmp_path)


def test_image_folder_input_errors(tmp_path):
    folder = _folder(tmp_path, ["a", "b", "c"])
    with pytest.raises(InputError, match=r"imgs: timestamps: an image folder needs"):
        open_camera_frames(folder)
    with pytest.raises(InputError, match=r"missing\.csv: timestamps: file not found"):
        open_camera_frames(folder, timestamps="csv:missing.csv", base=tmp_path)
    (tmp_path / "back.csv").write_text("1.0\n0.9\n1.1\n")
    with pytest.raises(InputError, match=r"back\.csv: line 2: .*goes backwards"):
        open_camera_frames(folder, timestamps="csv:back.csv", base=tmp_path)
    (tmp_path / "rep.csv").write_text("t\n1.0\n1.1\n1.1\n")
    with pytest.raises(InputError, match=r"rep\.csv: line 4: .*repeats"):
        open_camera_frames(folder, timestamps="csv:rep.csv", base=tmp_path)
    (tmp_path / "nan.csv").write_text("1.0\nabc\n1.1\n")
    with pytest.raises(InputError, match=r"nan\.csv: line 2: not a time"):
        read_timestamps_csv(tmp_path / "nan.csv")
    (folder / "d.png").write_bytes(b"not a png")
    (tmp_path / "ok.csv").write_text("1\n2\n3\n4\n")
    cam = open_camera_frames(folder, timestamps="csv:ok.csv", base=tmp_path)
    with pytest.raises(InputError, match=r"d\.png: image: cannot decode"):
        list(cam.frames())
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match=r"empty: source: no \.png"):
        open_camera_frames(empty, timestamps="csv:ok.csv", base=tmp_path)


# -------------------------------------------------------------------------------- bags

def _messages(types, stamps_ns, zero_headers=False):
    """Two raw rgb8 / mono8 Images and two jpeg / png CompressedImages."""
    Header, Time = types["std_msgs/msg/Header"], types["builtin_interfaces/msg/Time"]
    Image, Compressed = types["sensor_msgs/msg/Image"], types["sensor_msgs/msg/CompressedImage"]

    extra = {"seq": 0} if "seq" in Header.__dataclass_fields__ else {}  # ROS1 headers

    def header(ns):
        ns = 0 if zero_headers else ns
        return Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="cam", **extra)

    rgb = _image(0)[..., ::-1].copy()
    mono = _image(1)[..., 1].copy()
    raw = [Image(header=header(stamps_ns[0]), height=H, width=W, encoding="rgb8",
                 is_bigendian=0, step=W * 3, data=rgb.ravel()),
           Image(header=header(stamps_ns[1]), height=H, width=W, encoding="mono8",
                 is_bigendian=0, step=W, data=mono.ravel())]
    jpg = cv2.imencode(".jpg", _image(2), [cv2.IMWRITE_JPEG_QUALITY, 95])[1].ravel()
    png = cv2.imencode(".png", _image(3))[1].ravel()
    comp = [Compressed(header=header(stamps_ns[0]), format="jpeg", data=jpg),
            Compressed(header=header(stamps_ns[1]), format="png", data=png)]
    return raw, comp


def _write_bag(tmp_path, ros1=False, zero_headers=False, stamps_ns=(1_700_000_000_100_000_000,
                                                                     1_700_000_000_150_000_000)):
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    raw, comp = _messages(store.types, list(stamps_ns), zero_headers)
    if ros1:
        path, writer = tmp_path / "cam.bag", Writer1(tmp_path / "cam.bag")
        serialize = store.serialize_ros1
    else:
        path = tmp_path / "cam_bag"
        writer = Writer2(path, version=8, storage_plugin=StoragePlugin.MCAP)
        serialize = store.serialize_cdr
    with writer:
        c_raw = writer.add_connection("/cam/image_raw", "sensor_msgs/msg/Image", typestore=store)
        c_comp = writer.add_connection("/cam/image/compressed", "sensor_msgs/msg/CompressedImage",
                                       typestore=store)
        for k in range(2):
            log_ns = 1_800_000_000_000_000_000 + k * 40_000_000  # receive clock differs
            writer.write(c_raw, log_ns, serialize(raw[k], "sensor_msgs/msg/Image"))
            writer.write(c_comp, log_ns + 1, serialize(comp[k], "sensor_msgs/msg/CompressedImage"))
    return path


@pytest.mark.parametrize("ros1", [False, True])
def test_bag_image_topics(tmp_path, ros1):
    bag = _write_bag(tmp_path, ros1=ros1)
    raw = open_camera_frames(bag, topic="/cam/image_raw")
    np.testing.assert_allclose(raw.timestamps_s, [1_700_000_000.1, 1_700_000_000.15], atol=1e-6)
    assert raw.time_source == "bag header stamps"
    assert (raw.width_px, raw.height_px) == (W, H)
    frames = dict(raw.frames())
    np.testing.assert_array_equal(frames[0], _image(0))  # rgb8 swapped back to BGR
    np.testing.assert_array_equal(frames[1], np.repeat(_image(1)[..., 1:2], 3, axis=2))
    comp = open_camera_frames(bag, topic="/cam/image/compressed")
    np.testing.assert_allclose(comp.timestamps_s, raw.timestamps_s)
    frames = dict(comp.frames())
    assert _close(frames[0], _image(2))  # jpeg
    np.testing.assert_array_equal(frames[1], _image(3))  # png is lossless
    assert [i for i, _ in comp.frames(1)] == [1]


def test_bag_without_header_stamps_uses_receive_times(tmp_path):
    bag = _write_bag(tmp_path, zero_headers=True)
    cam = open_camera_frames(bag, topic="/cam/image_raw")
    np.testing.assert_allclose(cam.timestamps_s, [1_800_000_000.0, 1_800_000_000.04], atol=1e-6)
    assert cam.time_source.startswith("bag receive time")


def test_bag_input_errors(tmp_path):
    bag = _write_bag(tmp_path)
    with pytest.raises(InputError, match=r"cam_bag: topic: 2 .*name one"):
        open_camera_frames(bag)
    with pytest.raises(InputError, match=r"cam_bag: topic: no topic '/nope'"):
        open_camera_frames(bag, topic="/nope")
    for name, stamps_ns, what in [("back", (2_000_000_000, 1_000_000_000), "goes backwards"),
                                  ("rep", (2_000_000_000, 2_000_000_000), "repeats")]:
        (tmp_path / name).mkdir()
        bad = _write_bag(tmp_path / name, stamps_ns=stamps_ns)
        with pytest.raises(InputError, match=rf"cam_bag: /cam/image_raw\[1\]: .*{what}"):
            open_camera_frames(bad, topic="/cam/image_raw")
