"""The tree inspector: a web page per job (served by the search API, or one standalone file).

The routes are ``services.search.api.inspector``'s; this package holds the reads, the page and its
assets, so the demo and the CLI can build the standalone file without the API.
"""

from services.search.inspector.page import standalone_html, standalone_page
from services.search.inspector.queries import InspectorQueries

__all__ = ["InspectorQueries", "standalone_html", "standalone_page"]
