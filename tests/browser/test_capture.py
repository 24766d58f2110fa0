"""Start pages captured in the real Chromium: the example site, stored logins, a WebArena task file."""

from __future__ import annotations

import json
import re
import socket

import pytest

from browser_env import BrowserEnv, EnvConfig
from browser_env.capture import CaptureError, capture_start_page, capture_task_configs
from browser_env.login import LoginError, check_login, save_login, state_from_cookie_file
from services.search.schemas import SearchOptions
from services.search.tasks_io import config_jobs
from tests.browser.conftest import assert_webarena_page

pytestmark = pytest.mark.browser


def without_ids(text: str) -> str:
    """The page with its element ids blanked: Chromium numbers its nodes anew on every load."""
    return re.sub(r"^(\t*)\[\d+\]", r"\1[]", text, flags=re.MULTILINE)


def closed_port_url() -> str:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"http://127.0.0.1:{sock.getsockname()[1]}"


def sign_in(page) -> None:
    """A login script as a user writes one: fill the form, submit, wait for the account page."""
    page.get_by_label("Email").fill("emma.lopez@example.com")
    page.get_by_label("Password").fill("Password.123")
    page.get_by_role("button", name="Sign In").click()
    page.wait_for_url("**/account.html")


def test_capture_gives_the_page_observe_gives(env, browser, site_server) -> None:
    url = site_server.url("index.html")
    page = capture_start_page(env, url)
    assert page.text == env.observe().text  # the same load, byte for byte
    assert page.url == url and not page.redirected
    assert_webarena_page(env.last_snapshot)
    fresh = BrowserEnv(browser, EnvConfig(allowed_hosts=("127.0.0.1",)))
    try:
        observed = fresh.reset(url).text  # another load: the same page, other node ids
    finally:
        fresh.close()
    assert without_ids(page.text) == without_ids(observed)
    assert page.text.startswith("Tab 0 (current): Harbor Lane Market\n\n")


def test_several_start_tabs_leave_the_first_current(env, site_server) -> None:
    first, second = site_server.url("index.html"), site_server.url("electronics.html")
    page = capture_start_page(env, f"{first} |AND| {second}")
    header = page.text.split("\n\n", 1)[0]
    assert header == "Tab 0 (current): Harbor Lane Market | Tab 1: Electronics"
    assert page.url == first


def test_an_unreachable_site_is_a_capture_error_that_says_so(env) -> None:
    with pytest.raises(CaptureError, match="ERR_CONNECTION_REFUSED") as caught:
        capture_start_page(env, closed_port_url() + "/")
    assert caught.value.unreachable


def test_a_stored_login_from_a_script_opens_the_logged_in_page(env, browser, pages_server, tmp_path) -> None:
    state = save_login(
        browser, tmp_path / "shop_state.json", script=sign_in, start_url=pages_server.url("login/login.html")
    )
    cookies = json.loads(state.read_text())["cookies"]
    assert [(c["name"], c["value"]) for c in cookies] == [("session", "emma.lopez%40example.com")]
    account = pages_server.url("login/account.html")
    logged_in = capture_start_page(env, account, storage_state=state)
    assert "Signed in as emma.lopez@example.com" in logged_in.text and "My Orders" in logged_in.text
    anonymous = capture_start_page(env, account)
    assert "Please sign in" in anonymous.text and "Signed in" not in anonymous.text
    assert check_login(browser, state, account, expect="Signed in as") is None
    empty = save_login(browser, tmp_path / "nobody.json")
    assert "does not show 'Signed in as'" in check_login(browser, empty, account, expect="Signed in as")


COOKIE_JSON = [
    {"name": "session", "value": "kim", "domain": "127.0.0.1", "path": "/", "expirationDate": 4102444800,
     "sameSite": "lax"}
]  # fmt: skip


@pytest.mark.parametrize(
    ("name", "content"),
    [
        ("cookies.txt", "# Netscape HTTP Cookie File\n127.0.0.1\tFALSE\t/\tFALSE\t0\tsession\tkim\n"),
        ("cookies.json", json.dumps(COOKIE_JSON)),
    ],
)
def test_a_stored_login_from_a_cookie_file(env, browser, pages_server, tmp_path, name, content) -> None:
    exported = tmp_path / name
    exported.write_text(content)
    state = save_login(browser, tmp_path / "state.json", state=state_from_cookie_file(exported))
    page = capture_start_page(env, pages_server.url("login/account.html"), storage_state=state)
    assert "Signed in as kim" in page.text


def test_unusable_cookie_files_are_refused_with_the_reason(tmp_path) -> None:
    broken = tmp_path / "cookies.txt"
    broken.write_text("127.0.0.1\tFALSE\t/\n")
    with pytest.raises(LoginError, match=r"line 1: a cookies\.txt line has 7 tab-separated fields"):
        state_from_cookie_file(broken)
    nameless = tmp_path / "cookies.json"
    nameless.write_text('[{"value": "x", "domain": "a"}]')
    with pytest.raises(LoginError, match="a cookie without 'name'"):
        state_from_cookie_file(nameless)


def test_a_webarena_task_file_gets_its_start_pages(env, browser, site_server, pages_server, tmp_path) -> None:
    auth = tmp_path / ".auth"
    login_page = pages_server.url("login/login.html")
    save_login(browser, auth / "shopping_admin_state.json", script=sign_in, start_url=login_page)
    down = closed_port_url()
    shopping, admin = "__SHOPPING__", "__SHOPPING_ADMIN__"
    tasks = [  # (start_url, storage_state)
        (f"{shopping}/index.html", None),
        (f"{shopping}/index.html", None),
        (f"{admin}/login/account.html", "./.auth/shopping_admin_state.json"),
        ("__REDDIT__", None),
        ("__GITLAB__/p", None),
        (f"{shopping}/", "./.auth/shopping_state.json"),
        (f"{shopping}/no-such-page.html", None),
    ]
    configs = [
        {"task_id": i, "intent": f"task {i}", "start_url": url, "storage_state": state, "require_login": True}
        for i, (url, state) in enumerate(tasks)
    ]
    configs[0]["eval"] = {"reference_url": f"{shopping}/aurora.html"}
    sites = {"SHOPPING": site_server.base_url, "SHOPPING_ADMIN": pages_server.base_url, "REDDIT": down}
    filled, outcomes = capture_task_configs(configs, env, sites=sites, auth_dir=auth)
    assert [o.status for o in outcomes] == ["captured"] * 3 + ["failed"] * 4
    assert filled[0]["state"] == filled[1]["state"]  # one capture for both (the same node ids)
    assert filled[0]["start_url"] == f"{site_server.base_url}/index.html"
    assert (
        filled[0]["eval"]["reference_url"] == f"{site_server.base_url}/aurora.html"
    )  # as generate_test_data
    assert without_ids(filled[0]["state"]) == without_ids(
        capture_start_page(env, site_server.url("index.html")).text
    )
    assert "Signed in as emma.lopez@example.com" in filled[2]["state"]  # the config's stored login
    assert outcomes[3].unreachable_site == down and "unreachable" in outcomes[3].reason
    assert "set GITLAB=http://HOST:PORT" in outcomes[4].reason and outcomes[4].unreachable_site is None
    assert (
        "shopping_state.json is not in" in outcomes[5].reason and "websynth save-login" in outcomes[5].reason
    )
    assert "answered HTTP 404" in outcomes[6].reason
    assert filled[3] == configs[3]  # a failed config is written as it came, placeholders and all

    # what `websynth submit` does with the file: the captured configs are jobs, the others say why not
    jobs, rejected = config_jobs(filled, SearchOptions())
    assert [j.index for j in jobs] == [0, 1, 2]
    assert jobs[0].request.observation == filled[0]["state"]
    assert {r.index for r in rejected} == {3, 4, 5, 6}
    assert all("no start page" in r.reason for r in rejected)

    # the site comes up: a rerun on the output fills only what is missing
    sites["REDDIT"] = site_server.base_url
    again, second = capture_task_configs(filled, env, sites=sites, auth_dir=auth)
    assert [o.status for o in second][:4] == ["kept", "kept", "kept", "captured"]
    assert again[0]["state"] == filled[0]["state"] and again[3]["state"].startswith("Tab 0 (current): Harbor")
