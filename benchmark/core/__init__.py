"""The bottom layer: the records every stage passes (camera, poses, LED map, detections, estimates), units and photometry, seeds, exceptions, and the process's resources.

It imports nothing of occbench's above it."""
