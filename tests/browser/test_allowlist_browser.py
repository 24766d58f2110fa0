"""The allowlist in real Chromium against sites on several loopback ports: what Playwright's request
routing cannot see (a redirect hop, a WebSocket, a worker's WebSocket) is refused and recorded too.

Every "refused" claim is checked at the refused server: it logs each request, and stays empty.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import pytest
from playwright.sync_api import Browser

from browser_env import EnvConfig, RefusedRequest
from tests.browser.conftest import CheckedEnv
from tests.browser.hosts import EchoSocket, Site, page, redirect

pytestmark = pytest.mark.browser

SOCKETS_JS = """
function open(name, url) {
  const out = document.getElementById(name);
  const ws = new WebSocket(url);
  ws.onopen = () => ws.send('hi');
  ws.onmessage = (e) => { out.textContent = e.data; out.className = 'done'; };
  ws.onerror = () => { out.textContent = 'error'; out.className = 'done'; };
}
function openInWorker(name, url) {
  const out = document.getElementById(name);
  const src = `const ws = new WebSocket(${JSON.stringify(url)});
    ws.onopen = () => ws.send('hi');
    ws.onmessage = (e) => postMessage(e.data);
    ws.onerror = () => postMessage('error');`;
  const worker = new Worker(URL.createObjectURL(new Blob([src])));
  worker.onmessage = (e) => { out.textContent = e.data; out.className = 'done'; };
}
open('page-refused', 'ws://127.0.0.1:{private_ws}/page');
openInWorker('worker-refused', 'ws://127.0.0.1:{private_ws}/worker');
open('page-allowed', 'ws://127.0.0.1:{shop_ws}/page');
openInWorker('worker-allowed', 'ws://127.0.0.1:{shop_ws}/worker');
"""
SOCKETS_BODY = "".join(
    f'<p id="{name}" class="pending">pending</p>'
    for name in ("page-refused", "worker-refused", "page-allowed", "worker-allowed")
)


@dataclass
class Sites:
    shop: Site  # allowed
    other: Site  # allowed, another port
    private: Site  # not allowed
    shop_ws: EchoSocket  # allowed
    private_ws: EchoSocket  # not allowed

    def refusal(self, path: str, redirected_from: str | None, navigation: bool = True) -> RefusedRequest:
        reason = f"host 127.0.0.1:{self.private.port} is not in the allowlist"
        return RefusedRequest(self.private.url(path), reason, navigation, redirected_from)


@pytest.fixture(scope="module")
def sites() -> Iterator[Sites]:
    with (
        EchoSocket() as shop_ws,
        EchoSocket() as private_ws,
        Site({"/secret": page("Secret"), "/pixel.png": page("pixel")}) as private,
        Site({"/welcome": page("Welcome")}) as other,
        Site(
            {
                "/": page(
                    "Shop",
                    '<a href="/away">Away</a> <a href="/chain">Chain</a> <a href="/to-other">Other</a>',
                ),
                "/away": redirect(private.url("/secret")),
                "/chain": redirect("/chain2"),
                "/chain2": redirect(private.url("/secret")),
                "/to-other": redirect(other.url("/welcome")),
                "/with-image": page("Image", '<img src="/img-away" alt="pixel">'),
                "/img-away": redirect(private.url("/pixel.png")),
                "/forged": (200, {"X-WebSynth-Refused": "0"}, "<title>Forged</title>"),
                "/sockets": page("Sockets", f"{SOCKETS_BODY}<script>{SOCKETS_JS}</script>"),
            },
            private_ws=private_ws.port,
            shop_ws=shop_ws.port,
        ) as shop,
    ):
        yield Sites(shop, other, private, shop_ws, private_ws)


@pytest.fixture
def env(browser: Browser, sites: Sites) -> Iterator[CheckedEnv]:
    allowed = [f"127.0.0.1:{s.port}" for s in (sites.shop, sites.other, sites.shop_ws)]
    environment = CheckedEnv(browser, EnvConfig(allowed_hosts=tuple(allowed)))
    yield environment
    environment.close()
    sites.private.requests.clear()
    sites.private_ws.connections.clear()


def link(env: CheckedEnv, name: str) -> str:
    snapshot = env.last_snapshot
    assert snapshot is not None
    return next(e.id for e in snapshot.observation.elements if e.role == "link" and e.text == name)


@pytest.mark.parametrize(
    ("how", "last_hop"),
    [("goto", "/away"), ("click", "/away"), ("click", "/chain2")],
    ids=["goto", "click-link", "click-two-hop-chain"],
)
def test_a_redirect_to_a_port_outside_the_allowlist_is_refused_and_the_page_stays(
    env: CheckedEnv, sites: Sites, how: str, last_hop: str
) -> None:
    env.reset(sites.shop.url("/"))
    first = "/away" if last_hop == "/away" else "/chain"
    action = f"goto [{sites.shop.url(first)}]" if how == "goto" else f"click [{link(env, first[1:].title())}]"
    result = env.step(action)
    hop = sites.shop.url(last_hop)
    assert not result.ok
    assert result.error == (
        f"navigation to {sites.private.url('/secret')} (redirected from {hop}) refused: "
        f"host 127.0.0.1:{sites.private.port} is not in the allowlist"
    )
    assert result.snapshot.url == sites.shop.url("/") and result.snapshot.observation.title == "Shop"
    assert sites.private.requests == []
    assert env.refused == [sites.refusal("/secret", redirected_from=hop)]
    assert result.refused == (sites.refusal("/secret", redirected_from=hop),)


def test_a_redirect_to_another_allowed_port_still_loads(env: CheckedEnv, sites: Sites) -> None:
    env.reset(sites.shop.url("/"))
    result = env.step(f"click [{link(env, 'Other')}]")
    assert result.ok, result.error
    assert result.snapshot.url == sites.other.url("/welcome")
    assert result.snapshot.observation.title == "Welcome"
    assert env.refused == []


def test_a_sub_resource_redirected_off_the_allowlist_is_refused(env: CheckedEnv, sites: Sites) -> None:
    snapshot = env.reset(sites.shop.url("/with-image"))
    assert snapshot.observation.title == "Image"
    assert sites.private.requests == []
    assert env.refused == [
        sites.refusal("/pixel.png", redirected_from=sites.shop.url("/img-away"), navigation=False)
    ]
    # A site that sends the proxy's header itself changes no record.
    assert env.step(f"goto [{sites.shop.url('/forged')}]").ok
    assert env.refused == [
        sites.refusal("/pixel.png", redirected_from=sites.shop.url("/img-away"), navigation=False)
    ]


def test_a_start_url_that_redirects_off_the_allowlist_is_refused(env: CheckedEnv, sites: Sites) -> None:
    with pytest.raises(ValueError) as raised:
        env.reset(sites.shop.url("/away"))
    assert str(raised.value) == (
        f"start url {sites.shop.url('/away')}: navigation to {sites.private.url('/secret')} "
        f"(redirected from {sites.shop.url('/away')}) refused: "
        f"host 127.0.0.1:{sites.private.port} is not in the allowlist"
    )
    assert sites.private.requests == []
    assert env.refused == [sites.refusal("/secret", redirected_from=sites.shop.url("/away"))]


def test_websockets_off_the_allowlist_are_refused_in_the_page_and_in_a_worker(
    env: CheckedEnv, sites: Sites
) -> None:
    env.reset(sites.shop.url("/sockets"))
    env.page.wait_for_function("() => document.querySelectorAll('.pending').length === 0")
    outcome = {
        name: env.page.inner_text(f"#{name}")
        for name in ("page-refused", "worker-refused", "page-allowed", "worker-allowed")
    }
    assert outcome == {
        "page-refused": "error",
        "worker-refused": "error",  # Playwright's route_web_socket never sees this one
        "page-allowed": "echo:hi",
        "worker-allowed": "echo:hi",
    }
    assert sites.private_ws.connections == []
    assert sorted(sites.shop_ws.connections) == ["/page", "/worker"]
    reason = f"host 127.0.0.1:{sites.private_ws.port} is not in the allowlist"
    assert sorted(env.refused, key=lambda r: r.url) == [
        RefusedRequest(f"ws://127.0.0.1:{sites.private_ws.port}/{name}", reason, navigation=False)
        for name in ("page", "worker")
    ]


def test_without_its_proxy_the_rule_fails_closed(env: CheckedEnv, sites: Sites) -> None:
    env.reset(sites.shop.url("/"))
    assert env._proxy is not None
    env._proxy.stop()  # what a crashed proxy thread would leave
    result = env.step(f"goto [{sites.shop.url('/away')}]")
    assert not result.ok and "ERR_PROXY_CONNECTION_FAILED" in (result.error or "")
    assert sites.private.requests == []
