"""``mvrope export --format rosbag2``: rosbags reads the bag's messages back (deserialised) as the
sequence's images, depth, calibration with its lens, IMU samples, extrinsics and ground truth."""

from collections import defaultdict

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from export_helpers import POSE_TOL, padded_radtan, pose_from
from mvrope.export.rosbag2 import typestore
from mvrope.export.source import seconds_to_ns
from mvrope.io.readers import read_mvrope_folder
from mvrope.io.sequence_folder import depth_to_png_mm

TWIST_TOL_M_S = 1e-9
"""Body-frame twist rotated back into the world against EuRoC's world velocity: T_cam_imu's rotation
is EuRoC's, printed to 12 digits, so it is orthonormal to ~1e-12 only (measured 7e-12 m/s at 20 m/s)."""


def read_bag(path) -> dict:
    """topic -> [(bag time ns, message)], and "types": topic -> message type."""
    store = typestore()
    out = defaultdict(list)
    with Reader(path) as reader:
        out["types"] = {c.topic: c.msgtype for c in reader.connections}
        out["qos"] = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        for connection, t_ns, raw in reader.messages():
            out[connection.topic].append((t_ns, store.deserialize_cdr(raw, connection.msgtype)))
    return out


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def xyz(v) -> list[float]:
    return [v.x, v.y, v.z]


def xyzw(q) -> list[float]:
    return [q.x, q.y, q.z, q.w]


def image_pixels(msg) -> np.ndarray:
    dtype = {"rgb8": np.uint8, "16UC1": np.dtype("<u2")}[msg.encoding]
    channels = 3 if msg.encoding == "rgb8" else 1
    pixels = np.frombuffer(msg.data.tobytes(), dtype=dtype).reshape(msg.height, msg.width, channels)
    return pixels[..., 0] if channels == 1 else pixels


@pytest.fixture(scope="module")
def pinhole_bag(exported):
    return read_bag(exported("pinhole", "rosbag2"))


def test_the_bag_holds_every_stream_on_conventional_topics_with_their_message_types(generated, pinhole_bag):
    seq = read_mvrope_folder(generated("pinhole"))
    types = pinhole_bag["types"]
    assert types == {"/camera/color/image_raw": "sensor_msgs/msg/Image", "/camera/color/camera_info": "sensor_msgs/msg/CameraInfo",
                     "/camera/depth/image_raw": "sensor_msgs/msg/Image", "/camera/depth/camera_info": "sensor_msgs/msg/CameraInfo",
                     "/camera/right/image_raw": "sensor_msgs/msg/Image", "/camera/right/camera_info": "sensor_msgs/msg/CameraInfo",
                     "/imu/data": "sensor_msgs/msg/Imu", "/tf_static": "tf2_msgs/msg/TFMessage", "/tf": "tf2_msgs/msg/TFMessage",
                     "/ground_truth/pose": "geometry_msgs/msg/PoseStamped", "/ground_truth/odometry": "nav_msgs/msg/Odometry"}
    frame_ns = seconds_to_ns(seq.timestamps_s).tolist()
    for topic in types:
        if topic not in ("/imu/data", "/tf_static"):
            assert [t for t, _ in pinhole_bag[topic]] == frame_ns, topic
            assert [stamp_ns(m) for _, m in pinhole_bag[topic] if hasattr(m, "header")] in ([], frame_ns), topic
    assert pinhole_bag["qos"]["/tf_static"][0].durability.name == "TRANSIENT_LOCAL"


def test_images_and_depth_in_the_bag_are_the_recorded_ones(generated, pinhole_bag):
    seq = read_mvrope_folder(generated("pinhole"), undistort=False)
    for i, ((_, color), (_, depth), (_, right)) in enumerate(zip(pinhole_bag["/camera/color/image_raw"],
                                                                  pinhole_bag["/camera/depth/image_raw"],
                                                                  pinhole_bag["/camera/right/image_raw"])):
        frame = seq.frame(i)
        assert color.encoding == "rgb8" and color.step == 3 * color.width and color.header.frame_id == "camera_color_optical_frame"
        assert np.array_equal(image_pixels(color), frame.color_rgb)
        assert np.array_equal(image_pixels(right), frame.right_rgb) and right.header.frame_id == "camera_right_optical_frame"
        # 16UC1 millimetres, registered to the colour camera
        assert depth.encoding == "16UC1" and depth.is_bigendian == 0 and depth.header.frame_id == "camera_color_optical_frame"
        assert np.array_equal(image_pixels(depth), depth_to_png_mm(frame.depth_m))
        assert np.array_equal(image_pixels(depth) / np.float32(1000), frame.depth_m)


def test_camera_info_carries_k_p_and_the_stereo_baseline(generated, pinhole_bag):
    seq = read_mvrope_folder(generated("pinhole"))
    K = seq.intrinsics.K
    _, left = pinhole_bag["/camera/color/camera_info"][0]
    _, right = pinhole_bag["/camera/right/camera_info"][0]
    assert (left.width, left.height) == (160, 120) and left.distortion_model == "plumb_bob"
    assert np.array_equal(left.d, np.zeros(5)) and np.array_equal(left.k.reshape(3, 3), K)
    assert np.array_equal(left.p.reshape(3, 4), np.hstack([K, np.zeros((3, 1))]))
    baseline = seq.T_left_right[0, 3]
    assert right.p[3] == pytest.approx(-K[0, 0] * baseline, rel=1e-15) and np.array_equal(right.k, left.k)


def test_imu_messages_are_the_recorded_samples_with_no_orientation(generated, pinhole_bag):
    seq = read_mvrope_folder(generated("pinhole"))
    msgs = [m for _, m in pinhole_bag["/imu/data"]]
    assert [stamp_ns(m) for m in msgs] == seconds_to_ns(seq.imu.timestamps_s).tolist()
    assert np.array_equal([xyz(m.angular_velocity) for m in msgs], seq.imu.gyro_rad_s)
    assert np.array_equal([xyz(m.linear_acceleration) for m in msgs], seq.imu.accel_m_s2)
    params = seq.meta["sensors"]["imu"]["params"]
    assert msgs[0].orientation_covariance[0] == -1 and msgs[0].header.frame_id == "imu_link"
    assert msgs[0].angular_velocity_covariance[0] == pytest.approx(params["gyro_noise_density"] ** 2 * params["rate_hz"])


def test_tf_and_ground_truth_topics_give_the_sequence_poses_and_extrinsics(generated, pinhole_bag):
    seq = read_mvrope_folder(generated("pinhole"))
    (_, static), = pinhole_bag["/tf_static"]
    by_child = {t.child_frame_id: t for t in static.transforms}
    imu_cam = by_child["camera_color_optical_frame"]
    assert imu_cam.header.frame_id == "imu_link"
    T_imu_cam = pose_from(xyz(imu_cam.transform.translation), xyzw(imu_cam.transform.rotation))
    assert np.abs(T_imu_cam @ seq.T_cam_imu - np.eye(4)).max() < POSE_TOL
    right = by_child["camera_right_optical_frame"]
    assert right.header.frame_id == "camera_color_optical_frame"
    assert np.abs(pose_from(xyz(right.transform.translation), xyzw(right.transform.rotation)) - seq.T_left_right).max() < POSE_TOL
    for i, ((_, tf), (_, pose), (_, odom)) in enumerate(zip(pinhole_bag["/tf"], pinhole_bag["/ground_truth/pose"],
                                                            pinhole_bag["/ground_truth/odometry"])):
        (t,) = tf.transforms
        assert (t.header.frame_id, t.child_frame_id) == ("world", "imu_link")
        T_world_imu = pose_from(xyz(t.transform.translation), xyzw(t.transform.rotation))
        assert np.abs(T_world_imu - seq.T_world_cam[i] @ seq.T_cam_imu).max() < POSE_TOL
        assert pose.header.frame_id == "world"
        T_world_cam = pose_from(xyz(pose.pose.position), xyzw(pose.pose.orientation))
        assert np.abs(T_world_cam - seq.T_world_cam[i]).max() < POSE_TOL
        assert odom.child_frame_id == "imu_link"
        assert np.abs(pose_from(xyz(odom.pose.pose.position), xyzw(odom.pose.pose.orientation)) - T_world_imu).max() < POSE_TOL


def test_odometry_twist_is_the_body_velocity_of_the_euroc_ground_truth_in_the_body_frame(generated, exported, pinhole_bag):
    from mvrope.io.readers.euroc import read_groundtruth_csv

    gt = read_groundtruth_csv(exported("pinhole", "euroc") / "mav0" / "state_groundtruth_estimate0" / "data.csv")
    seq = read_mvrope_folder(generated("pinhole"))
    for i, (_, odom) in enumerate(pinhole_bag["/ground_truth/odometry"]):
        R_world_imu = (seq.T_world_cam[i] @ seq.T_cam_imu)[:3, :3]
        assert np.abs(R_world_imu @ xyz(odom.twist.twist.linear) - gt["v_m_s"][i]).max() < TWIST_TOL_M_S


@pytest.mark.parametrize("name, model", [("d435", "plumb_bob"), ("fisheye", "equidistant")])
def test_camera_info_keeps_the_lens_in_ros_terms_and_the_images_as_recorded(generated, exported, name, model):
    seq = read_mvrope_folder(generated(name), undistort=False)
    bag = read_bag(exported(name, "rosbag2"))
    _, info = bag["/camera/color/camera_info"][0]
    coeffs = seq.meta["distortion"]["coefficients"]
    assert info.distortion_model == model
    assert np.array_equal(info.d, padded_radtan(coeffs) if model == "plumb_bob" else coeffs)
    I = seq.intrinsics
    assert info.k.tolist() == [I.fx, 0.0, I.cx, 0.0, I.fy, I.cy, 0.0, 0.0, 1.0]
    _, color = bag["/camera/color/image_raw"][0]
    assert np.array_equal(image_pixels(color), seq.frame(0).color_rgb)
