%YAML 1.2
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 228.20941762983702, 0., 319.16449802861808, 0.,
       227.93884780151697, 240.99067387320628, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.063221854354566759, 0.004849923673512343, 0., 0., 0. ]
rms_reprojection_error_px: 0.11818804585890814
image_count: 8.
