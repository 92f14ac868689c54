"""Where the learner keeps compiled rollouts (JAX's persistent compilation cache)."""

from __future__ import annotations

from ros2_pilco.core.backend import compilation_cache_dir


def test_compilation_cache_dir_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.delenv("ROS2_PILCO_JAX_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compilation_cache_dir() == tmp_path / "xdg" / "ros2_pilco" / "jax"
    monkeypatch.setenv("ROS2_PILCO_JAX_CACHE", str(tmp_path / "mine"))
    assert compilation_cache_dir() == tmp_path / "mine"
    monkeypatch.setenv("ROS2_PILCO_JAX_CACHE", "off")
    assert compilation_cache_dir() is None
    monkeypatch.setenv("ROS2_PILCO_JAX_CACHE", str(tmp_path / "mine"))
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "jax"))  # JAX's own setting wins
    assert compilation_cache_dir() is None


def test_compiled_functions_land_in_the_cache_directory(tmp_path):
    import os
    import subprocess
    import sys

    code = ("import jax, jax.numpy as jnp\n"
            "from ros2_pilco.core.backend import enable_jax_x64\n"
            "enable_jax_x64()\n"
            "jax.config.update('jax_persistent_cache_min_compile_time_secs', 0.0)\n"
            "print(float(jax.jit(lambda x: jnp.sin(x) * 2.0)(jnp.arange(3.0)).sum()))\n")
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["ROS2_PILCO_JAX_CACHE"] = str(tmp_path / "cache")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert any(p.name.endswith("-cache") for p in (tmp_path / "cache").iterdir())
