%YAML 1.2
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 604.23398658158828, 0., 321.60906937950153, 0.,
       602.77340909203883, 236.76145081572807, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.21750513442753391, 0.10252041714239771,
       0.00059756915306221519, -0.00061618763074652828,
       -0.041962938479661552 ]
rms_reprojection_error_px: 0.10006164692483253
image_count: 10.
