"""What a database failure means to the person who configured the URL, in one line.

Two mistakes are common on a first run: a database that does not exist or cannot be reached, and
one that exists but was never migrated. Both surface as SQLAlchemy driver errors with a long
traceback; the commands and the search API turn them into this message instead.
"""

from __future__ import annotations

from sqlalchemy import exc as sa_exc
from sqlalchemy.engine import make_url


def _where(url: str) -> str:
    try:
        return make_url(url).render_as_string(hide_password=True)
    except sa_exc.ArgumentError:
        return url


def _missing_table(error: sa_exc.DBAPIError) -> bool:
    text = str(error.orig)
    return "no such table" in text or type(error.orig).__name__ == "UndefinedTable"


def database_problem(error: BaseException, url: str) -> str | None:
    """The message for a database that cannot be reached or has no schema; None for other errors."""
    if not isinstance(error, sa_exc.OperationalError | sa_exc.ProgrammingError):
        return None
    if _missing_table(error):
        return f"the database {_where(url)} has no WebSynthesis tables: run `websynth db upgrade` against it"
    if isinstance(error, sa_exc.ProgrammingError):
        return None
    reason = str(error.orig).strip().splitlines()[0] if str(error.orig).strip() else type(error.orig).__name__
    return (
        f"cannot use the database {_where(url)}: {reason}. Check WEBSYNTH_DATABASE_URL "
        "(and create the database first, e.g. `createdb NAME`, if it does not exist)"
    )
