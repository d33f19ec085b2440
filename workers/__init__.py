"""Celery workers: thin tasks that take ids and paths and call surgvil_label.pipeline."""
