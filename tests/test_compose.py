import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(shutil.which("docker-compose") is None, reason="docker-compose not installed")


def compose(*args, **env):
    return subprocess.run(["docker-compose", *args], cwd=ROOT, capture_output=True, text=True,
                          env={**os.environ, **env}, timeout=60)


def test_compose_file_is_valid_and_names_its_services():
    result = compose("--profile", "tools", "config", "--services", POSTGRES_PASSWORD="secret")
    assert result.returncode == 0, result.stderr
    assert set(result.stdout.split()) == {"db", "redis", "label"}


def test_compose_refuses_to_start_without_a_database_password():
    env = {k: v for k, v in os.environ.items() if k != "POSTGRES_PASSWORD"}
    result = subprocess.run(["docker-compose", "config", "-q"], cwd=ROOT, capture_output=True, text=True, env=env, timeout=60)
    assert result.returncode != 0
    assert "set POSTGRES_PASSWORD" in result.stderr
