"""scripts/api_audit.py: magjax's JAX/Flax/optax/orbax names, resolved against the installed set or a JAX source tree."""

import pathlib
import textwrap

from scripts import api_audit

REPO = pathlib.Path(__file__).resolve().parents[1]


def test_every_name_magjax_uses_resolves_on_the_installed_set(capsys):
    assert api_audit.main([]) == 0, capsys.readouterr().out
    out = capsys.readouterr().out
    for name in ("jax.sharding.NamedSharding", "jax.lax.scan", "flax.linen.Dense", "optax.adamw",
                 "orbax.checkpoint.CheckpointManager", "jax.config:jax_compilation_cache_dir"):
        assert f"`{name}`" in out


def test_aliases_and_maximal_chains_are_collected(tmp_path):
    f = tmp_path / "m.py"
    f.write_text(textwrap.dedent("""
        import jax
        import jax.numpy as jnp
        from jax.sharding import PartitionSpec as P
        import numpy as np
        x = jnp.clip(np.zeros(3), 0, 1)
        k = jax.random.split(jax.random.key(0))
        s = P("data")
        jax.config.update("jax_log_compiles", True)
        y = x.shape
    """))
    names = api_audit.uses_in(f)
    assert {"jax.numpy.clip", "jax.random.split", "jax.random.key", "jax.sharding.PartitionSpec",
            "jax.config.update", "jax.config:jax_log_compiles"} <= names
    assert "jax.random" not in names and "jax" not in names  # covered by longer chains
    assert not any(n.startswith("numpy") or n.startswith("x.") for n in names)


def test_a_missing_or_deprecated_name_is_reported():
    assert api_audit.resolve("jax.numpy.clip") == ("ok", "")
    assert api_audit.resolve("jax.numpy.no_such_function")[0] == "missing"
    assert api_audit.resolve("jax.config:jax_no_such_option")[0] == "missing"


def test_source_tree_check_reads_definitions_and_deprecation_tables(tmp_path):
    (tmp_path / "jax/numpy").mkdir(parents=True)
    (tmp_path / "jax/_src").mkdir()
    (tmp_path / "jax/__init__.py").write_text(
        "from jax._src.api import jit as jit\n_deprecations = {\n    \"pmap\": (\"gone\", None),\n}\n")
    (tmp_path / "jax/numpy/__init__.py").write_text("from jax._src.numpy import clip as clip\n")
    (tmp_path / "jax/_src/config.py").write_text("log_compiles = bool_state('jax_log_compiles', False)\n")
    check = api_audit.resolve_in_source
    assert check("jax.jit", tmp_path) == ("ok", "")
    assert check("jax.numpy.clip", tmp_path) == ("ok", "")
    assert check("jax.pmap", tmp_path)[0] == "deprecated"
    assert check("jax.numpy.cross", tmp_path)[0] == "missing"
    assert check("jax.config:jax_log_compiles", tmp_path) == ("ok", "")
    assert check("jax.config:jax_other", tmp_path)[0] == "missing"


def test_a_wrong_source_tree_is_one_line_and_status_2(tmp_path, capsys):
    assert api_audit.main(["--jax-src", str(tmp_path)]) == 2
    assert "no jax/__init__.py" in capsys.readouterr().err
