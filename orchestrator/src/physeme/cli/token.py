"""``physeme token ...``: create, list and revoke API tokens (direct database access).

For the operator of the service: these commands open the database themselves (the same
``--store-url`` / ``PHYSEME_STORE_URL`` as ``physeme serve``), so the first admin token
can be made before any token exists.
"""

from __future__ import annotations

import enum
from typing import TYPE_CHECKING, Annotated

import typer
from rich.table import Table

from physeme.cli.common import OutputFormat, StoreUrl, console, err_console, open_store, print_json

if TYPE_CHECKING:
    from physeme.store import ApiToken

# The store (SQLAlchemy, Alembic) is imported inside the commands, so that other
# `physeme` commands do not pay for it.


class Role(str, enum.Enum):
    """The roles of :class:`physeme.store.TokenRole`, as CLI choices (a test keeps them equal)."""

    viewer = "viewer"
    submitter = "submitter"
    admin = "admin"


app = typer.Typer(help="Create, list and revoke API tokens of the REST service (operator).")

Output = Annotated[OutputFormat, typer.Option(help="table for people, json for programs.")]


@app.callback()
def token() -> None:
    """Create, list and revoke API tokens of the REST service (operator)."""


def _as_dict(token: ApiToken) -> dict[str, object]:
    return {
        "id": token.id,
        "name": token.name,
        "role": str(token.role),
        "created_at": token.created_at.isoformat(),
        "revoked_at": token.revoked_at.isoformat() if token.revoked_at else None,
    }


@app.command("create")
def create_command(
    name: Annotated[str, typer.Argument(help="Who or what will hold the token.")],
    role: Annotated[
        Role,
        typer.Option(
            case_sensitive=False,
            help="viewer: read; submitter: also submit and cancel jobs; admin: everything.",
        ),
    ] = Role.viewer,
    store_url: StoreUrl = None,
    output: Output = OutputFormat.table,
) -> None:
    """Create a token and print its secret, once: it cannot be shown again."""
    if not 0 < len(name) <= 200:
        raise typer.BadParameter("must have 1 to 200 characters", param_hint="NAME")
    from physeme.store import TokenRole, create_token, make_session_factory

    engine = open_store(store_url)
    try:
        with make_session_factory(engine).begin() as session:
            row, secret = create_token(session, name=name, role=TokenRole(role.value))
            described = _as_dict(row)
    finally:
        engine.dispose()
    if output is OutputFormat.json:
        print_json({**described, "token": secret})
        return
    err_console.print(
        f"token {described['id']} ({name!r}, {role.value}) created; this is its only copy:",
        highlight=False,
    )
    typer.echo(secret)


@app.command("list")
def list_command(
    all_: Annotated[bool, typer.Option("--all", help="Include revoked tokens.")] = False,
    store_url: StoreUrl = None,
    output: Output = OutputFormat.table,
) -> None:
    """List tokens (ids, names, roles; the store keeps no secrets)."""
    from physeme.store import list_tokens, make_session_factory

    engine = open_store(store_url)
    try:
        with make_session_factory(engine)() as session:
            rows = [_as_dict(t) for t in list_tokens(session, include_revoked=all_)]
    finally:
        engine.dispose()
    if output is OutputFormat.json:
        print_json(rows)
        return
    table = Table("id", "name", "role", "created", "revoked")
    for row in rows:
        table.add_row(
            str(row["id"]),
            str(row["name"]),
            str(row["role"]),
            str(row["created_at"]),
            str(row["revoked_at"] or ""),
        )
    console.print(table)


@app.command("revoke")
def revoke_command(
    token_id: Annotated[
        int, typer.Argument(min=1, max=2**31 - 1, help="The token's id (see `token list`).")
    ],
    store_url: StoreUrl = None,
    output: Output = OutputFormat.table,
) -> None:
    """Revoke a token: requests with it get 401 from then on (idempotent)."""
    from physeme.store import make_session_factory, revoke_token

    engine = open_store(store_url)
    try:
        with make_session_factory(engine).begin() as session:
            described = _as_dict(revoke_token(session, token_id))
    finally:
        engine.dispose()
    if output is OutputFormat.json:
        print_json(described)
        return
    console.print(f"token {token_id} ({described['name']!r}) revoked", highlight=False)
