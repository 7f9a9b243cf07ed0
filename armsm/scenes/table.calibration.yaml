armsm_table_version: 1
method: projective
created: 2026-12-17T17:11:07+0000
image_width: 640
image_height: 480
table_z_mm: -60.0
layout:
  family: tag36h11
  tag_size_mm: 30.0
  origin: null
  reference: null
  table_z_mm: -60.0
  tags:
  - id: 0
    x_mm: 150
    y_mm: 150
    yaw_deg: 0
    size_mm: 30
  - id: 4
    x_mm: 150
    y_mm: -150
    yaw_deg: 0
    size_mm: 30
  - id: 1
    x_mm: 270
    y_mm: 100
    yaw_deg: 0
    size_mm: 30
  - id: 2
    x_mm: 290
    y_mm: 0
    yaw_deg: 0
    size_mm: 30
  - id: 3
    x_mm: 270
    y_mm: -100
    yaw_deg: 0
    size_mm: 30
residuals:
- id: 0
  dx_mm: 0.0184
  dy_mm: 0.0049
- id: 1
  dx_mm: -0.0061
  dy_mm: -0.0141
- id: 2
  dx_mm: -0.0097
  dy_mm: 0.0138
- id: 3
  dx_mm: 0.0632
  dy_mm: -0.0273
- id: 4
  dx_mm: 0.0244
  dy_mm: 0.0106
rms_residual_mm: 0.0356
max_residual_mm: 0.0688
homography:
- - -0.00034033974141580104
  - -0.9996760813379985
  - 319.37063663091357
- - -0.9999983218958055
  - 0.00015503222604982614
  - 439.3195719388463
- - -1.2049881076851688e-06
  - 4.951316446166364e-07
  - 1.0
camera:
  armsm_version: 1
  image_width: 640
  image_height: 480
  camera_name: camera
  camera_matrix:
    rows: 3
    cols: 3
    data:
    - 600.0
    - 0.0
    - 319.5
    - 0.0
    - 600.0
    - 239.5
    - 0.0
    - 0.0
    - 1.0
  distortion_model: plumb_bob
  distortion_coefficients:
    rows: 1
    cols: 5
    data:
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
  rectification_matrix:
    rows: 3
    cols: 3
    data:
    - 1.0
    - 0.0
    - 0.0
    - 0.0
    - 1.0
    - 0.0
    - 0.0
    - 0.0
    - 1.0
  projection_matrix:
    rows: 3
    cols: 4
    data:
    - 600.0
    - 0.0
    - 319.5
    - 0.0
    - 0.0
    - 600.0
    - 239.5
    - 0.0
    - 0.0
    - 0.0
    - 1.0
    - 0.0
camera_pose:
  R_wc:
  - - -2.302200782078323e-05
    - -0.9999998564864189
    - -0.0005352542654974355
  - - -0.9999999918761838
    - 2.2954899552174446e-05
    - 0.00012538223475513664
  - - -0.0001253699300531838
    - 0.0005352571476999174
    - -0.9999998488910719
  t_wc_mm:
  - 200.19969670492569
  - -0.1901498706336604
  - 539.972925270278
