%YAML 1.2
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 228.50066559661238, 0., 319.38155288596664, 0.,
       228.14015761601786, 241.04082394695865, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.061866485188091069, 0.0043970430100914084, 0., 0., 0. ]
rms_reprojection_error_px: 0.10947203942608509
image_count: 13.
