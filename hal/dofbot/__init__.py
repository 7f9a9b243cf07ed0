"""Yahboom DOFBOT (Pro over I2C, SE over serial): servo mapping, register bus, kinematics, driver,
register-level emulators and the track-and-grasp preset.

Modules: ``servos`` (angle <-> raw), ``bus`` (the register protocol over I2C and serial),
``kinematics`` (FK/IK from the URDF chain, mm and degrees), ``driver`` (``DofbotArm``),
``emulator`` (in-memory SMBus and a pty serial peer), ``preset`` (the seed's numbers).
"""
