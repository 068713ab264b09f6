"""The 1-DoF pneumatic testbed (§3.3, App. B): MuJoCo slide joint + valve/chamber model."""
