"""Pieces of the service that need no server: settings and the data-root check."""

from __future__ import annotations

from pathlib import Path

import pytest
from physeme.api import ApiSettings
from physeme.api.errors import PathOutsideRootsError
from physeme.api.paths import resolve_in_roots


def test_settings_come_from_the_environment(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("PHYSEME_API_PORT", "9123")
    monkeypatch.setenv("PHYSEME_API_DATA_ROOTS", f"{tmp_path / 'a'},{tmp_path / 'b'}")
    monkeypatch.setenv("PHYSEME_API_MAX_BODY_BYTES", "2048")
    settings = ApiSettings()
    assert settings.port == 9123
    assert settings.data_roots == [
        (tmp_path / "a").resolve(),
        (tmp_path / "b").resolve(),
    ]
    assert settings.max_body_bytes == 2048
    assert settings.cors_origins == []
    monkeypatch.setenv("PHYSEME_API_DATA_ROOTS", f'["{tmp_path}"]')
    monkeypatch.setenv(
        "PHYSEME_API_CORS_ORIGINS", "https://a.example,https://b.example"
    )
    settings = ApiSettings()
    assert settings.data_roots == [tmp_path.resolve()]
    assert settings.cors_origins == ["https://a.example", "https://b.example"]


def test_paths_must_stay_inside_a_root(tmp_path: Path) -> None:
    first, second = (tmp_path / "one").resolve(), (tmp_path / "two").resolve()
    roots = [first, second]
    assert resolve_in_roots("runs/a", roots) == first / "runs" / "a"
    assert resolve_in_roots(str(second / "x"), roots) == second / "x"
    assert resolve_in_roots(str(first), roots) == first
    for bad in (
        "../x",
        "runs/../../x",
        "/etc/passwd",
        str(tmp_path / "onex"),
        "a\x00b",
    ):
        with pytest.raises(PathOutsideRootsError):
            resolve_in_roots(bad, roots)
    with pytest.raises(PathOutsideRootsError, match="no data roots"):
        resolve_in_roots("a", [])


def test_constants_kept_apart_for_import_speed_agree_with_the_store() -> None:
    from physeme.api.schemas import IDEMPOTENCY_KEY_MAX
    from physeme.cli.token import Role
    from physeme.store import TokenRole
    from physeme.store.jobs import MAX_IDEMPOTENCY_KEY

    assert IDEMPOTENCY_KEY_MAX == MAX_IDEMPOTENCY_KEY
    assert [r.value for r in Role] == [r.value for r in TokenRole]
