"""One default library everywhere, and the shipped copy never stale."""

from __future__ import annotations

from mplib import MotionPrimitiveLibrary, bundled_library, learn_default_library, libraries_close


def test_shipped_default_library_is_what_the_code_learns() -> None:
    shipped = bundled_library()
    fresh = learn_default_library()
    assert libraries_close(fresh, shipped), (
        "mplib/data/default_library.json is stale: run `python experiments/regenerate_default_library.py`")
    assert shipped.provenance["method"] == "probs" and len(shipped) == 16
    assert all("/" not in d or d.startswith("mplib/data/") for d in shipped.provenance["data"])


def test_libraries_close_detects_a_change() -> None:
    lib = bundled_library()
    data = lib.to_dict()
    data["primitives"][3]["weights"][0][5] += 1e-3
    assert not libraries_close(lib, MotionPrimitiveLibrary.from_dict(data))
    assert libraries_close(lib, MotionPrimitiveLibrary.from_dict(lib.to_dict()))


def test_env_and_cli_share_the_default() -> None:
    import sim._cli
    from sim._envs import resolve_library

    assert resolve_library(None) is bundled_library()
    assert sim._cli._load_library(None, "primitives") is bundled_library()
