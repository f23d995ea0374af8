"""scans: measure built models (3D scans with Open3D, photos with OpenCV) against their design."""
