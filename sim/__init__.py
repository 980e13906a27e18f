"""The MuJoCo world: Talos built from the controller's robot description, sensors, environments."""
