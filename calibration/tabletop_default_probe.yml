%YAML 1.2
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 228.44605960660053, 0., 319.34542634570903, 0.,
       228.06831350871317, 241.05868101891107, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.061159199241476517, 0.0041596660968841468, 0., 0., 0. ]
rms_reprojection_error_px: 0.1003193778078845
image_count: 12.
