from bottlefarm import cli


def test_compile_cache_default_override_and_off(monkeypatch, tmp_path):
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.delenv("BOTTLEFARM_JAX_CACHE", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert cli.enable_compile_cache() == str(tmp_path / ".cache/bottlefarm/jax")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", "/elsewhere")  # an explicit JAX setting wins
    monkeypatch.setenv("BOTTLEFARM_JAX_CACHE", str(tmp_path / "mine"))
    assert cli.enable_compile_cache() == "/elsewhere"
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
    assert cli.enable_compile_cache() == str(tmp_path / "mine")
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
    monkeypatch.setenv("BOTTLEFARM_JAX_CACHE", "off")
    assert cli.enable_compile_cache() is None
    import os

    assert "JAX_COMPILATION_CACHE_DIR" not in os.environ
