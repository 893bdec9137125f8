"""A sequence as a ROS 2 bag (rosbag2 format version 8, sqlite3 storage, CDR messages of ROS 2
Jazzy's definitions), written with the pure-Python ``rosbags`` library: no ROS install needed.

::

    OUT/metadata.yaml, OUT/OUT.db3, OUT/export.json

Topics (message stamp = bag time = the sequence's time in integer nanoseconds; frames as in
REP 103/105, OpenCV optical axes for the cameras)::

    /camera/color/image_raw      sensor_msgs/msg/Image       rgb8, as recorded     camera_color_optical_frame
    /camera/color/camera_info    sensor_msgs/msg/CameraInfo  K, P = [K | 0], R = I; D and distortion_model
                                 "plumb_bob" (k1 k2 p1 p2 k3) or "equidistant" (k1 k2 k3 k4)
    /camera/depth/image_raw      sensor_msgs/msg/Image       16UC1, millimetres (REP 118's integer form,
                                 as OpenNI and RealSense publish it), 0 = no reading; registered to the
                                 colour image, so its frame is camera_color_optical_frame
    /camera/depth/camera_info    the colour camera's CameraInfo
    /camera/right/image_raw      sensor_msgs/msg/Image       rgb8 (stereo)   camera_right_optical_frame
    /camera/right/camera_info    as the left's, with P's Tx = -fx * baseline (a rectified pair)
    /imu/data                    sensor_msgs/msg/Imu         imu.csv, frame imu_link; no orientation
                                 (orientation_covariance[0] = -1); covariances density^2 * rate
    /tf_static                   tf2_msgs/msg/TFMessage      once, transient-local: imu_link ->
                                 camera_color_optical_frame (T_imu_cam), camera_color_optical_frame ->
                                 camera_right_optical_frame (T_left_right)
    /tf                          tf2_msgs/msg/TFMessage      ground truth per frame: world -> the root
                                 sensor frame (imu_link with an IMU, else camera_color_optical_frame)
    /ground_truth/pose           geometry_msgs/msg/PoseStamped  T_world_cam of the colour camera, frame world
    /ground_truth/odometry       nav_msgs/msg/Odometry       with an IMU whose state the simulation
                                 reproduces: the IMU body's pose in world, its twist in imu_link

The world frame is the scene's (z up, gravity -z). A SLAM system that publishes its own /tf may
want the bag's ground truth out of the way: ``ros2 bag play OUT --remap /tf:=/ground_truth/tf``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mvrope.errors import MvropeError
from mvrope.export.files import quaternions_xyzw
from mvrope.export.source import ExportSource
from mvrope.geometry.transforms import invert_transform
from mvrope.io.sequence_folder import depth_to_png_mm

FORMAT = "rosbag2"
BAG_VERSION = 8
"""rosbag2 metadata version (ROS 2 Jazzy's)."""
WORLD = "world"
COLOR_FRAME = "camera_color_optical_frame"
RIGHT_FRAME = "camera_right_optical_frame"
IMU_FRAME = "imu_link"
TOPICS = {"color": "/camera/color/image_raw", "color_info": "/camera/color/camera_info",
          "depth": "/camera/depth/image_raw", "depth_info": "/camera/depth/camera_info",
          "right": "/camera/right/image_raw", "right_info": "/camera/right/camera_info",
          "imu": "/imu/data", "tf": "/tf", "tf_static": "/tf_static",
          "pose": "/ground_truth/pose", "odometry": "/ground_truth/odometry"}
MSGTYPES = {"color": "sensor_msgs/msg/Image", "color_info": "sensor_msgs/msg/CameraInfo",
            "depth": "sensor_msgs/msg/Image", "depth_info": "sensor_msgs/msg/CameraInfo",
            "right": "sensor_msgs/msg/Image", "right_info": "sensor_msgs/msg/CameraInfo",
            "imu": "sensor_msgs/msg/Imu", "tf": "tf2_msgs/msg/TFMessage", "tf_static": "tf2_msgs/msg/TFMessage",
            "pose": "geometry_msgs/msg/PoseStamped", "odometry": "nav_msgs/msg/Odometry"}


def check(source: ExportSource) -> None:
    source.require_nonnegative_times("a ROS 2 bag")


def typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _static_qos():
    """/tf_static's QoS as tf2's static broadcaster offers it: reliable, transient local, depth 1."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    infinite = QosTime(9223372036, 854775807)  # rmw's "infinite" duration, as rosbag2 records it
    return [Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, infinite, infinite,
                QosLiveliness.AUTOMATIC, infinite, False)]


class _Messages:
    """Builders of the messages this export writes (rosbags dataclasses of one typestore)."""

    def __init__(self, store):
        self.store = store
        self.t = store.types

    def header(self, ns: int, frame_id: str):
        Time, Header = self.t["builtin_interfaces/msg/Time"], self.t["std_msgs/msg/Header"]
        return Header(stamp=Time(sec=int(ns) // 1_000_000_000, nanosec=int(ns) % 1_000_000_000), frame_id=frame_id)

    def image(self, ns: int, frame_id: str, pixels: np.ndarray, encoding: str):
        data = np.ascontiguousarray(pixels)
        if data.dtype == np.uint16:
            data = data.astype("<u2")
        h, w = data.shape[:2]
        return self.t["sensor_msgs/msg/Image"](
            header=self.header(ns, frame_id), height=h, width=w, encoding=encoding, is_bigendian=0,
            step=w * data.itemsize * (data.shape[2] if data.ndim == 3 else 1), data=data.reshape(-1).view(np.uint8))

    def camera_info(self, ns: int, frame_id: str, source: ExportSource, tx: float = 0.0):
        I, lens = source.intrinsics, source.lens
        if lens is not None and lens.is_fisheye:
            model, d = "equidistant", list(lens.coeffs)
        else:
            model = "plumb_bob"
            d = (list(lens.coeffs) if lens is not None else []) + [0.0] * (5 - (len(lens.coeffs) if lens else 0))
        K = I.K
        P = np.concatenate([K, [[tx], [0.0], [0.0]]], axis=1)
        roi = self.t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        return self.t["sensor_msgs/msg/CameraInfo"](
            header=self.header(ns, frame_id), height=I.height, width=I.width, distortion_model=model,
            d=np.asarray(d, dtype=np.float64), k=K.reshape(-1).astype(np.float64), r=np.eye(3).reshape(-1),
            p=P.reshape(-1).astype(np.float64), binning_x=0, binning_y=0, roi=roi)

    def vector3(self, v):
        return self.t["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def quaternion(self, q_xyzw):
        return self.t["geometry_msgs/msg/Quaternion"](x=float(q_xyzw[0]), y=float(q_xyzw[1]), z=float(q_xyzw[2]),
                                                      w=float(q_xyzw[3]))

    def pose(self, T: np.ndarray):
        p = T[:3, 3]
        return self.t["geometry_msgs/msg/Pose"](position=self.t["geometry_msgs/msg/Point"](
            x=float(p[0]), y=float(p[1]), z=float(p[2])), orientation=self.quaternion(quaternions_xyzw(T)[0]))

    def transform(self, ns: int, parent: str, child: str, T: np.ndarray):
        transform = self.t["geometry_msgs/msg/Transform"](translation=self.vector3(T[:3, 3]),
                                                          rotation=self.quaternion(quaternions_xyzw(T)[0]))
        return self.t["geometry_msgs/msg/TransformStamped"](header=self.header(ns, parent), child_frame_id=child,
                                                            transform=transform)

    def tf(self, transforms):
        return self.t["tf2_msgs/msg/TFMessage"](transforms=list(transforms))

    def pose_stamped(self, ns: int, frame_id: str, T: np.ndarray):
        return self.t["geometry_msgs/msg/PoseStamped"](header=self.header(ns, frame_id), pose=self.pose(T))

    def imu(self, ns: int, gyro, accel, gyro_var: float, accel_var: float):
        orientation_cov = np.zeros(9)
        orientation_cov[0] = -1.0  # sensor_msgs/Imu: no orientation estimate
        return self.t["sensor_msgs/msg/Imu"](
            header=self.header(ns, IMU_FRAME), orientation=self.quaternion((0.0, 0.0, 0.0, 1.0)),
            orientation_covariance=orientation_cov, angular_velocity=self.vector3(gyro),
            angular_velocity_covariance=(np.eye(3) * gyro_var).reshape(-1),
            linear_acceleration=self.vector3(accel), linear_acceleration_covariance=(np.eye(3) * accel_var).reshape(-1))

    def odometry(self, ns: int, T_world_imu: np.ndarray, v_world, w_imu):
        t = self.t
        twist = t["geometry_msgs/msg/Twist"](linear=self.vector3(T_world_imu[:3, :3].T @ np.asarray(v_world)),
                                             angular=self.vector3(w_imu))
        return t["nav_msgs/msg/Odometry"](
            header=self.header(ns, WORLD), child_frame_id=IMU_FRAME,
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(T_world_imu), covariance=np.zeros(36)),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))


def write(source: ExportSource, out: Path, name: str, progress=None) -> dict:
    """Write the bag's files into ``out`` (an empty folder that becomes the folder ``name``: the
    storage file is named after it); returns export.json's "streams"."""
    from rosbags.rosbag2 import Writer

    store = typestore()
    m = _Messages(store)
    stereo, has_imu, has_gt = source.has_stereo, source.has_imu, source.T_world_cam is not None
    depth_present = source.frame(0, {"depth_m"}).depth_m is not None
    state = source.body_state() if has_imu and has_gt else None
    keys = ["color", "color_info"] + (["depth", "depth_info"] if depth_present else []) \
        + (["right", "right_info"] if stereo else []) + (["imu"] if has_imu else []) \
        + (["tf_static"] if (stereo or has_imu) else []) + (["tf", "pose"] if has_gt else []) \
        + (["odometry"] if state is not None and state.velocity_world_m_s is not None else [])
    # rosbags names the storage file after its folder and wants to create that folder itself
    bag_dir = out / name
    with Writer(bag_dir, version=BAG_VERSION) as writer:
        conns = {key: writer.add_connection(TOPICS[key], MSGTYPES[key], typestore=store,
                                            offered_qos_profiles=_static_qos() if key == "tf_static" else ())
                 for key in keys}

        def put(key, ns, msg):
            writer.write(conns[key], int(ns), store.serialize_cdr(msg, MSGTYPES[key]))

        first_ns = int(min(source.timestamps_ns[0], source.imu_ns[0] if has_imu else source.timestamps_ns[0]))
        if "tf_static" in conns:
            statics = []
            if has_imu:
                statics.append(m.transform(first_ns, IMU_FRAME, COLOR_FRAME, invert_transform(source.T_cam_imu)))
            if stereo:
                statics.append(m.transform(first_ns, COLOR_FRAME, RIGHT_FRAME, source.T_left_right))
            put("tf_static", first_ns, m.tf(statics))
        imu_next = 0
        if has_imu:
            params = source.imu_params or {}
            rate = source.imu_rate_hz
            gyro_var = params.get("gyro_noise_density", 0.0) ** 2 * rate
            accel_var = params.get("accel_noise_density", 0.0) ** 2 * rate

        def imu_until(ns_limit):
            nonlocal imu_next
            while has_imu and imu_next < len(source.imu_ns) and source.imu_ns[imu_next] <= ns_limit:
                k = imu_next
                put("imu", source.imu_ns[k], m.imu(source.imu_ns[k], source.imu.gyro_rad_s[k],
                                                   source.imu.accel_m_s2[k], gyro_var, accel_var))
                imu_next += 1

        root = IMU_FRAME if has_imu else COLOR_FRAME
        baseline_tx = -source.intrinsics.fx * float(source.T_left_right[0, 3]) if stereo else 0.0
        for i, ns in enumerate(source.timestamps_ns):
            imu_until(ns)
            frame = source.frame(i, {"depth_m", "right_rgb"})
            put("color", ns, m.image(ns, COLOR_FRAME, frame.color_rgb, "rgb8"))
            put("color_info", ns, m.camera_info(ns, COLOR_FRAME, source))
            if depth_present:
                if frame.depth_m is None:
                    raise MvropeError(f"{source.path}: frame {i} has no depth image where frame 0 has one")
                put("depth", ns, m.image(ns, COLOR_FRAME, depth_to_png_mm(frame.depth_m), "16UC1"))
                put("depth_info", ns, m.camera_info(ns, COLOR_FRAME, source))
            if stereo:
                if frame.right_rgb is None:
                    raise MvropeError(f"{source.path}: frame {i} has no right image (NNNN_right.png)")
                put("right", ns, m.image(ns, RIGHT_FRAME, frame.right_rgb, "rgb8"))
                put("right_info", ns, m.camera_info(ns, RIGHT_FRAME, source, baseline_tx))
            if has_gt:
                T_world_cam = source.T_world_cam[i]
                T_world_root = state.T_world_imu[i] if state is not None else T_world_cam
                put("tf", ns, m.tf([m.transform(ns, WORLD, root, T_world_root)]))
                put("pose", ns, m.pose_stamped(ns, WORLD, T_world_cam))
                if "odometry" in conns:
                    put("odometry", ns, m.odometry(ns, state.T_world_imu[i], state.velocity_world_m_s[i],
                                                   state.angular_velocity_imu_rad_s[i]))
            if progress is not None:
                progress(i + 1, len(source))
        imu_until(np.iinfo(np.int64).max)
    for f in bag_dir.iterdir():  # the bag's files up into OUT; metadata.yaml names them relative to it
        os.replace(f, out / f.name)
    bag_dir.rmdir()
    streams = {TOPICS[key]: MSGTYPES[key] for key in keys}
    streams["left_out"] = ["ground-truth depth, masks, NOCS maps, object poses", "imu_gt.csv"]
    return streams
