"""Browser pages and the viser 3D review view, served by the API."""
