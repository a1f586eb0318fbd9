"""Camera and radar preprocessing into the graphs' input arrays (numpy/OpenCV only)."""
