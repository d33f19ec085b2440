"""The labeling service over HTTP (FastAPI): upload, episodes, review, export. Calls surgvil_label; the library never imports it."""
