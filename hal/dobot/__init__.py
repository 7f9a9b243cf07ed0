"""Dobot Magician: protocol codec, links (serial, UDP), driver, kinematics and device simulator."""
