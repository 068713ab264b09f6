"""Bring your own robot: any MJCF plus a TOML actuator table as a pneumatic plant (docs/your_robot.md)."""
