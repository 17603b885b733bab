"""TorchRL transforms of dipole_trl: depth -> point cloud, image resize and random crop.

* :func:`depth_to_point_cloud` / :class:`DepthToPointCloud`: back-project a depth frame
  to world-frame points, crop them to the workspace, farthest-point-sample ``N`` of them.
* :func:`farthest_point_sampling`: FPS with the ``fpsample`` (CPU) or torch backend.
* :class:`ImageResize`, :class:`RandomCrop`: uint8 images resized to the policy's
  resolution, and Diffusion Policy's train-time random crop (centre crop in eval).
* :class:`CameraPipeline` (``real_camera.py``, needs OpenCV): real RGB-D frames of one or
  more cameras -> the policy's image and fused point cloud (undistortion, depth hole
  filling, ``INTER_AREA`` resizing, view fusion), the steps one frame at a time in
  ``frame_ops.py`` (:func:`undistort_frame`, :func:`fill_depth_holes`,
  :func:`square_resize`, :func:`decimate_depth`).
"""

from dipole_trl.transforms.fps import farthest_point_sampling, fps_coverage
from dipole_trl.transforms.image import ImageResize, RandomCrop, resize_intrinsics
from dipole_trl.transforms.point_cloud import (
    DepthToPointCloud,
    PointCloudSample,
    back_project,
    depth_to_point_cloud,
)
from dipole_trl.transforms.real_camera import CameraPipeline
from dipole_trl.transforms.frame_ops import (
    decimate_depth,
    fill_depth_holes,
    square_resize,
    undistort_frame,
)

__all__ = [
    "CameraPipeline",
    "DepthToPointCloud",
    "ImageResize",
    "PointCloudSample",
    "RandomCrop",
    "back_project",
    "decimate_depth",
    "depth_to_point_cloud",
    "farthest_point_sampling",
    "fill_depth_holes",
    "fps_coverage",
    "resize_intrinsics",
    "square_resize",
    "undistort_frame",
]
