"""Geometry of a rectified pair: disparity to depth, XYZ and point clouds (the camera rig itself is
`litematch_sdk.camera`)."""
