%YAML 1.2
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 603.99524394946263, 0., 323.33831909681226, 0.,
       602.5323359655066, 236.69294378677844, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.2153253843529789, 0.082819973293901228,
       0.00071116170035942397, -0.00023257070699099808,
       0.032638180593273829 ]
rms_reprojection_error_px: 0.089510339276873088
image_count: 18.
