"""The failure page's HTML links: hostile names stay text, URLs carry the query exactly, under the
server's base path. Read back with the standard library's HTML parser, not our own code."""

from __future__ import annotations

from html.parser import HTMLParser
from urllib.parse import parse_qs, urlsplit

import pytest

from dashboards import links as L


class _Links(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.links: list[tuple[dict, str]] = []
        self.tags: list[str] = []
        self._open: dict | None = None

    def handle_starttag(self, tag, attrs):  # noqa: ANN001
        self.tags.append(tag)
        if tag == "a":
            self._open = dict(attrs)
            self.links.append((self._open, ""))

    def handle_data(self, data):  # noqa: ANN001
        if self._open is not None:
            attrs, text = self.links[-1]
            self.links[-1] = (attrs, text + data)

    def handle_endtag(self, tag):  # noqa: ANN001
        if tag == "a":
            self._open = None


@pytest.mark.parametrize("base", ["", "/", "ghost", "/lab/ghost/"])
def test_links_carry_the_query_under_the_base_path_and_names_stay_text(base):
    hostile = 'ep"><script>alert(1)</script>&x=1'
    name = "<img src=x onerror=alert(1)> rollout & co.mcap"
    html = L.table(["rollout", "why"], [[L.a(name, L.episode_href(base, hostile, 7, compare="o&p=1")),
                                         L.cell("<b>not bold</b>")]])
    p = _Links()
    p.feed(html)
    assert "script" not in p.tags and "img" not in p.tags and "b" not in p.tags  # all text, no element
    [(attrs, text)] = p.links
    assert text == name and set(attrs) == {"href"}
    url = urlsplit(attrs["href"])
    prefix = base.strip("/")
    assert url.path == (f"/{prefix}/" if prefix else "/")
    assert parse_qs(url.query) == {"episode": [hostile], "step": ["7"], "compare": ["o&p=1"]}
