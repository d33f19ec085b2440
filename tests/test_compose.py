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
    result = compose("--profile", "tools", "--profile", "gpu", "config", "--services", POSTGRES_PASSWORD="secret")
    assert result.returncode == 0, result.stderr
    assert set(result.stdout.split()) == {"db", "redis", "api", "worker", "gpu-worker", "label"}


def test_the_service_runs_on_postgres_and_redis_and_publishes_the_api_on_loopback_only():
    import yaml

    config = yaml.safe_load(compose("--profile", "gpu", "config", POSTGRES_PASSWORD="secret").stdout)
    services = config["services"]
    for name in ("api", "worker", "gpu-worker"):
        env = services[name]["environment"]
        assert env["SURGVIL_DATABASE_URL"] == "postgresql+psycopg://surgvil:secret@db:5432/surgvil"
        assert env["SURGVIL_BROKER_URL"].startswith("redis://redis:")
        assert services[name]["volumes"] == ["data:/data:rw"]
    assert services["api"]["ports"] == ["127.0.0.1:8000:8000/tcp"]
    assert all("ports" not in services[name] for name in ("db", "redis", "worker", "gpu-worker"))
    assert services["gpu-worker"]["command"] == ["worker", "--queues", "gpu"]


def test_compose_refuses_to_start_without_a_database_password():
    env = {k: v for k, v in os.environ.items() if k != "POSTGRES_PASSWORD"}
    result = subprocess.run(["docker-compose", "config", "-q"], cwd=ROOT, capture_output=True, text=True, env=env, timeout=60)
    assert result.returncode != 0
    assert "set POSTGRES_PASSWORD" in result.stderr
