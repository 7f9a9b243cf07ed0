# The seed system's table (port drop-off, seed 001): tag 0 is the origin tag, tag 4 the
# reference tag at a known arm position (x = 150, y = -150 mm); tags 1-3 are the drop-off spots
# (white -> 1, black -> 2, red -> 3). Arm frame of the Dobot Magician, mm and degrees; the table
# plane is 60 mm below the shoulder. Use it with: armsm calibrate table IMAGE --layout seed ...
family: tag36h11
tag_size_mm: 30            # edge of the black square
origin: 0                  # used by the seed method
reference: 4               # used by the seed method
table_z_mm: -60
tags:                      # known tags lying flat on the table, arm frame, mm and degrees
  - {id: 0, x_mm: 150, y_mm: 150, yaw_deg: 0}
  - {id: 4, x_mm: 150, y_mm: -150, yaw_deg: 0}
  - {id: 1, x_mm: 270, y_mm: 100, yaw_deg: 0}
  - {id: 2, x_mm: 290, y_mm: 0, yaw_deg: 0}
  - {id: 3, x_mm: 270, y_mm: -100, yaw_deg: 0}
