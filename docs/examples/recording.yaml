# An example recording manifest (docs/RECORDING.md): one LiDAR writing a PCD file per
# sweep, named by its stamp, and two phones. Paths are relative to this file.
#   freecap import path/to/this/folder --out session && freecap run session --out result
format: freecap-recording
version: 1
name: court_0412
lidar:
  source: lidar/                  # lidar/1699999999123456789.pcd, ... (ns detected)
  timestamps: auto
  level_ground: true              # the sensor leans: level the ground at z = 0
  # for a bag instead: source: capture.bag (or a ROS2 bag folder), topic: /points
cameras:
  - id: phone1
    source: videos/phone1.mp4     # per-frame PTS from the container
    intrinsics: calib/phone1.yaml # OpenCV calibration (camera_matrix, distortion_coefficients)
  - id: phone2
    source: videos/phone2.mov
    intrinsics: {hfov_deg: 69}    # no calibration: approximate, marked so in the result
    # keypoints: openpose/phone2/ # 2D keypoints computed elsewhere (else they are detected)
