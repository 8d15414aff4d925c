"""Emulator of the Inteco-style two-wheel ABS rig: physics, actuators, sensors, firmware."""
