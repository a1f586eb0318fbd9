"""Frame sources: the nuScenes / TruckScenes table readers, `Frame` (recorded or live), PCD files, input errors."""
