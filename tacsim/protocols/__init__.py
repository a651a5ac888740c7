"""Data-collection protocols of the T3 paper: the gantry (probe presses) and the Franka arm (6-DoF exploration)."""
