# The seed's table (armsm/scenes/table.yaml) set up for `armsm calibrate arm`: a tag on a card held
# face up by the gripper (the end-effector tag: its offset from the tool point in the end
# effector's frame — x along the tool direction r, y to its left, z up — and its yaw relative to
# r; hidden from the calibration, which solves it), and the Magician's repeatability (each motion
# ends within 0.2 mm of its target while the arm reports the target). Arm frame, mm, degrees.
#   armsm calibrate arm --hal sim://armsm/scenes/armcal.yaml --camera sim://armsm/scenes/armcal.yaml \
#     --intrinsics armsm/scenes/armcal.camera.yaml --tag-dz 4 --table-z -60 -o table.yaml
version: 1
fps: 30
seed: 1
camera: {fx: 600, fy: 600, cx: 319.5, cy: 239.5, width: 640, height: 480,
         pose: {overhead: {center: [200, 0, -60], height: 600}}}
table_z_mm: -60
arm_repeatability_mm: 0.2
effector_tag: {id: 9, size_mm: 30, offset_mm: [22, 3, 4], yaw_deg: 90}
tags:
  - {id: 0, x_mm: 150, y_mm: 150, yaw_deg: 0, size_mm: 30}
  - {id: 4, x_mm: 150, y_mm: -150, yaw_deg: 0, size_mm: 30}
  - {id: 1, x_mm: 270, y_mm: 100, yaw_deg: 0, size_mm: 30}
  - {id: 2, x_mm: 290, y_mm: 0, yaw_deg: 0, size_mm: 30}
  - {id: 3, x_mm: 270, y_mm: -100, yaw_deg: 0, size_mm: 30}
bricks:
  - {color: red, x_mm: 200, y_mm: 60, yaw_deg: 20}
  - {color: white, x_mm: 220, y_mm: -40, yaw_deg: -35}
  - {color: black, x_mm: 170, y_mm: -10, yaw_deg: 80}
effects: {noise_sigma: 2.0, blur_sigma_px: 0.6}
