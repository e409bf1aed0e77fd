%YAML 1.2
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 605.44702651723924, 0., 321.21942693509192, 0.,
       603.65630908951459, 235.69745143100627, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.21414007435788526, 0.07616062724658626,
       0.0011535362045957235, -0.00068719387541775132,
       0.0029390723143168547 ]
rms_reprojection_error_px: 0.10328010138399291
image_count: 10.
