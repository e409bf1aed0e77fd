%YAML 1.2
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 228.31594606370842, 0., 319.07414466392538, 0.,
       228.01763718586636, 240.94957323958087, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.061956104926757287, 0.0038434055701920197, 0., 0., 0. ]
rms_reprojection_error_px: 0.11115718645498728
image_count: 6.
