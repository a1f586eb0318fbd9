"""Recorded-drive sources: nuScenes / TruckScenes readers and the generated recording."""
