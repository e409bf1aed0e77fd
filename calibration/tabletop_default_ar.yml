%YAML 1.2
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 604.77930203086464, 0., 323.10247536271959, 0.,
       603.23409970263322, 235.88359136615679, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.21433943692150206, 0.070542407229994747,
       0.00077600444378874756, -0.00027960176455921122,
       0.06309476272522703 ]
rms_reprojection_error_px: 0.08794559428948337
image_count: 18.
