"""Report, leaderboard and the static page (benchmark/report/).

The page is checked in a real headless Chromium over the DevTools protocol (a minimal stdlib
websocket client below, so no extra dependency): it loads without console errors, the table
sorts on a real mouse click, every image loads.  Without Chromium that test is skipped
(install: ``apt-get install -y chromium``).
"""
from __future__ import annotations

import base64
import json
import os
import re
import shutil
import socket
import struct
import subprocess
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pandas as pd
import pytest

from benchmark.score import metrics as ev
from benchmark import report as rp
from benchmark.data.store import atomic_write

REPO = Path(__file__).resolve().parent.parent


# ------------------------------------------------------------------------------ synthetic data
def synthetic_per_frame(seed: int = 0, counts=(3, 4, 5, 6, 7, 8, 9), grid=4, solvers=("alpha", "beta_2")):
    """A per_frame table shaped like the pipeline's: grid poses on a 2 × 2 m floor, per-frame CRLB."""
    g = np.random.default_rng(seed)
    xs = np.linspace(0.25, 1.75, grid)
    rows, fid = [], 0
    for pid, (y, x) in enumerate([(y, x) for y in xs for x in xs]):
        for k in counts:
            f = f"frame_{fid:06d}"
            fid += 1
            corner = (x in (xs[0], xs[-1])) and (y in (xs[0], xs[-1]))
            cap = max(2, k - 2) if corner else k
            b = 0.004 * (1 + 6 / k)
            for si, s in enumerate(solvers):
                e = g.normal(0, b * (1 + si), 3)
                ok = cap >= 3 and not (si == 1 and g.random() < 0.1)
                if ok and si == 0 and g.random() < 0.05:
                    e = e + np.array([0.4, 0.0, 0.3])          # a wrong root
                rows.append(dict(frame_id=f, pose_id=pid, led_count=k, captured_leds=cap, solver=s, ok=ok,
                                 reason="" if ok else "too few LEDs",
                                 x_m=x + e[0] if ok else np.nan, y_m=y + e[1] if ok else np.nan,
                                 z_m=e[2] if ok else np.nan, true_x_m=x, true_y_m=y, true_z_m=0.0,
                                 time_ms=float(g.uniform(1, 20) * (1 + 3 * si)),
                                 crlb_x_m=b / 2, crlb_y_m=b / 2, crlb_z_m=b / 3,
                                 crlb_rmse_3d_m=b * np.sqrt(1 / 4 + 1 / 4 + 1 / 9) if cap >= 3 else np.inf))
    return pd.DataFrame(rows)


META_A = {"package_version": "0.1.0", "dataset_hash": "sha256:" + "ab" * 32}
META_B = {"package_version": "0.1.0", "dataset_hash": "sha256:" + "cd" * 32, "note": "second scene"}


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("results")
    scored = ev.score_frames(synthetic_per_frame())
    m = ev.metrics(scored)
    scored2 = ev.score_frames(synthetic_per_frame(seed=1, counts=(4, 9), grid=2))
    m2 = ev.metrics(scored2)
    rp.write_scene_report(scored, m, "paper-sim", root / "paper-sim", room_size_m=(2.0, 2.0, 2.0))
    rp.write_scene_report(scored2, m2, "ci small", root / "ci small", room_size_m=(2.0, 2.0, 2.2))
    res = [("paper-sim", m, META_A), ("ci small", m2, META_B)]
    rp.write_leaderboard(res, root / "LEADERBOARD.md")
    rp.write_index_html(res, root / "index.html")
    return {"root": root, "scored": scored, "metrics": m, "res": res}


# ------------------------------------------------------------------------------- scene report
def test_scene_report_files(results):
    d = results["root"] / "paper-sim"
    names = {p.name for p in d.iterdir()}
    assert {"metrics.csv", "metrics_by_captured.csv", "per_frame.csv", "summary.md", "rmse_vs_leds.png",
            "pe_cdf.png", "pe_map_alpha.png", "pe_map_beta_2.png"} <= names
    assert not [n for n in names if n.startswith(".") or n.endswith(".tmp")], "temporary files left behind"

    m = pd.read_csv(d / "metrics.csv")
    need = ["solver", "led_count", "rmse_x_m", "rmse_y_m", "rmse_z_m", "rmse_3d_m", "median_m", "p90_m",
            "fail_rate", "n_frames", "crlb_rmse_3d_m", "efficiency"]
    assert set(need) <= set(m.columns)
    np.testing.assert_allclose(m["rmse_3d_m"], results["metrics"]["rmse_3d_m"], rtol=1e-9)
    pf = pd.read_csv(d / "per_frame.csv")
    assert len(pf) == len(results["scored"])
    assert {"pe_m", "ex", "ey", "ez", "failed", "failure"} <= set(pf.columns)

    for name in ("rmse_vs_leds.png", "pe_cdf.png", "pe_map_alpha.png"):
        img = mpimg.imread(d / name)
        assert img.shape[0] > 300 and img.shape[1] > 600, name
        assert img[..., :3].std() > 0.05, f"{name} looks blank"

    md = (d / "summary.md").read_text()
    assert "| solver | LEDs on | frames | failed | solvable frames | failed of solvable | RMSE_x (mm)" in md
    assert "By number of LEDs captured" in md
    for name in ("rmse_vs_leds.png", "pe_cdf.png", "pe_map_alpha.png"):
        assert f"]({name})" in md


def test_scene_report_deterministic(results, tmp_path):
    """Same inputs, same bytes (what `occbench leaderboard --check` relies on)."""
    scored, m = results["scored"], results["metrics"]
    rp.write_scene_report(scored, m, "paper-sim", tmp_path / "a", room_size_m=(2.0, 2.0, 2.0))
    for p in sorted((results["root"] / "paper-sim").iterdir()):
        assert (tmp_path / "a" / p.name).read_bytes() == p.read_bytes(), p.name


def test_plots_drawn_in_worker_processes_are_the_bytes_drawn_here(results, tmp_path, monkeypatch):
    from benchmark.core import proc

    monkeypatch.setattr(proc, "cores", lambda: 1)     # no workers: every plot in this process
    rp.write_scene_report(results["scored"], results["metrics"], "paper-sim", tmp_path / "a",
                          room_size_m=(2.0, 2.0, 2.0))
    pngs = sorted((results["root"] / "paper-sim").glob("*.png"))
    assert len(pngs) == 4
    for p in pngs:
        assert (tmp_path / "a" / p.name).read_bytes() == p.read_bytes(), p.name


def test_atomic_write_keeps_old_file_on_failure(tmp_path, monkeypatch):
    p = tmp_path / "x.md"
    atomic_write(p, "old\n")

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        atomic_write(p, "new\n")
    assert p.read_text() == "old\n"
    assert [q.name for q in tmp_path.iterdir()] == ["x.md"]


# -------------------------------------------------------------------------------- leaderboard
def _m(rows):
    base = {c: np.nan for c in ev.METRIC_COLUMNS}
    return pd.DataFrame([{**base, "n_frames": 16, **r} for r in rows])


def test_leaderboard_ranking_and_literature(tmp_path):
    m = _m([
        dict(solver="slow_good", led_count=9, rmse_3d_m=0.002, fail_rate=0.0),
        dict(solver="fast_bad", led_count=9, rmse_3d_m=0.010, fail_rate=0.0),
        dict(solver="tie_fails", led_count=9, rmse_3d_m=0.010, fail_rate=0.25),
        dict(solver="never", led_count=9, rmse_3d_m=np.nan, fail_rate=1.0),
        dict(solver="fast_bad", led_count=3, rmse_3d_m=0.001, fail_rate=0.0),   # not the max count
        dict(solver="slow_good", led_count=3, rmse_3d_m=0.050, fail_rate=0.5),
    ])
    rows = rp.leaderboard_rows([("s", m, META_A)])
    assert [r["solver"] for r in rows] == ["slow_good", "fast_bad", "tie_fails", "never"]
    assert [r["rank"] for r in rows] == [1, 2, 3, 4]

    out = rp.write_leaderboard([("s", m, META_A), ("other", m, META_B)], tmp_path / "LEADERBOARD.md")
    md = out.read_text()
    table = md[md.index("## s"):md.index("## other")]
    assert table.index("| 1 | slow_good |") < table.index("| 2 | fast_bad |") < table.index("| 4 | never |")
    assert "sha256:abababababab" in table and "0.1.0" in table
    assert "note: second scene" in md
    # The study's figures sit in their own, clearly labelled block, after every measured table.
    lit = md.index("## Reported in the literature")
    assert lit > md.index("## other")
    block = md[lit:]
    for fig in ("5.5", "22.5", "6.2", "3.2", "33", "ADOA"):
        assert fig in block
    assert "22.5" not in md[:lit]


# The study's reported figures, as the study gives them ("What the study reports" and Table III),
# written out here independently of benchmark/report/literature.yaml.
STUDY_RESULTS = [("simulation, 200 × 200 × 200 cm", "3", "about 5.5"),
                 ("simulation, 200 × 200 × 200 cm", "more than 6", "about 0"),
                 ("experiment, 146 × 206 × 248.5 cm", "3", "about 22.5"),
                 ("experiment, 146 × 206 × 248.5 cm", "9", "6.2")]
TABLE_III = [("angle difference of arrival (ADOA)", 3, "3-D", "none", 3.2),
             ("trilateration", 3, "2-D", "none", 5),
             ("hybrid received-signal-strength + angle of arrival", 1, "2-D", "gyroscope", 10),
             ("geometric", 3, "3-D", "inclinometer, magnetometer", 33),
             ("4-LED scheme", 4, "3-D", "gyroscope", 9)]


def test_literature_file_carries_the_study_figures():
    lit = rp.REPORTED_LITERATURE
    assert [(r["setting"], r["leds"], r["total_rmse_cm"]) for r in lit["results"]] == STUDY_RESULTS
    assert [(r["system"], r["leds"], r["type"], r["extra_sensors"], r["pe_cm"])
            for r in lit["other_systems"]] == TABLE_III
    assert lit["study"].startswith("Investigation of the Impact of Number of LEDs on an OCC based Indoor "
                                   "Positioning System")
    assert "above 5 cm at its corners" in lit["pe_map"]


def test_literature_file_is_checked():
    """A malformed figure in the data file is refused, naming the entry and the field."""
    from benchmark.report import literature

    good = literature.load_literature()
    bad = {**good, "other_systems": [{**good["other_systems"][0], "pe_cm": "3.2 cm"}]}
    with pytest.raises(RuntimeError, match=r"other_systems\[0\]\.pe_cm"):
        literature._check(bad, "literature.yaml")


def test_page_assets_are_package_data(results):
    """The page's CSS and JS ship with the package (pyproject's package-data) and are inlined."""
    from importlib import resources

    static = resources.files("benchmark.report").joinpath("static")
    css, js = (static / "page.css").read_text(), (static / "page.js").read_text()
    assert "table.sortable" in css and "sortBy" in js
    page = (results["root"] / "index.html").read_text()
    assert f"<style>\n{css}</style>" in page and f"<script>\n{js}</script>" in page
    pyproject = (REPO / "pyproject.toml").read_text()
    assert re.search(r'"benchmark\.report" = \[[^]]*"static/\*\.css"[^]]*"static/\*\.js"', pyproject)
    assert re.search(r'"benchmark\.report" = \[[^]]*"literature\.yaml"', pyproject)


# ---------------------------------------------------------------------------------- the page
def _page_refs(html_text: str) -> list[str]:
    return re.findall(r'(?:src|href)="([^"]*)"', html_text)


def test_index_html_is_static(results):
    page = results["root"] / "index.html"
    text = page.read_text()
    for ref in _page_refs(text):
        assert not re.match(r"^(https?:)?//", ref), f"network reference {ref}"
    imgs = re.findall(r'<img src="([^"]*)"', text)
    assert len(imgs) == 2 * 4                                 # 2 scenes × (rmse, cdf, 2 maps)
    for src in imgs:
        assert (page.parent / urllib.parse.unquote(src)).is_file(), src
    assert "Reported in the literature" in text and 'class="sortable"' in text


# ---- a minimal Chrome DevTools Protocol client over a stdlib websocket
class _WebSocket:
    def __init__(self, url: str, timeout: float):
        u = urllib.parse.urlparse(url)
        self.sock = socket.create_connection((u.hostname, u.port), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET {u.path} HTTP/1.1\r\nHost: {u.hostname}:{u.port}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n")
                          .encode())
        buf = b""
        while b"\r\n\r\n" not in buf:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("websocket handshake: connection closed")
            buf += chunk
        head, self.buf = buf.split(b"\r\n\r\n", 1)
        if b" 101 " not in head.split(b"\r\n")[0]:
            raise ConnectionError(f"websocket handshake refused: {head[:200]!r}")

    def _frame(self, op: int, data: bytes) -> None:
        mask = os.urandom(4)
        n = len(data)
        hdr = bytes([0x80 | op]) + (bytes([0x80 | n]) if n < 126 else
                                    bytes([0x80 | 126]) + struct.pack(">H", n) if n < 65536 else
                                    bytes([0x80 | 127]) + struct.pack(">Q", n))
        arr = np.frombuffer(data, dtype=np.uint8)
        m = np.frombuffer(mask * (n // 4 + 1), dtype=np.uint8)[:n]
        self.sock.sendall(hdr + mask + (arr ^ m).tobytes())

    def send(self, text: str) -> None:
        self._frame(0x1, text.encode())

    def _read(self, n: int) -> bytes:
        while len(self.buf) < n:
            chunk = self.sock.recv(1 << 16)
            if not chunk:
                raise ConnectionError("websocket closed")
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def recv(self) -> str:
        msg = b""
        while True:
            b0, b1 = self._read(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._read(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._read(8))[0]
            mask = self._read(4) if b1 & 0x80 else None
            data = self._read(n)
            if mask:
                data = bytes(b ^ mask[i % 4] for i, b in enumerate(data))
            op = b0 & 0x0F
            if op == 0x8:
                raise ConnectionError("websocket closed by the browser")
            if op == 0x9:
                self._frame(0xA, data)
                continue
            if op in (0x0, 0x1, 0x2):
                msg += data
                if b0 & 0x80:
                    return msg.decode()

    def close(self) -> None:
        try:
            self._frame(0x8, b"")
        except OSError:
            pass
        self.sock.close()


class _Browser:
    """Headless Chromium with one page target, driven over CDP."""

    def __init__(self, exe: str, timeout: float = 30.0):
        self.timeout = timeout
        self.profile = tempfile.mkdtemp(prefix="occbench-chromium-")
        flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--disable-dev-shm-usage", "--remote-debugging-port=0", f"--user-data-dir={self.profile}",
                 "--window-size=1280,900", "about:blank"]
        self.proc = subprocess.Popen([exe, *flags], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        port_file = Path(self.profile) / "DevToolsActivePort"
        t0 = time.monotonic()
        while not (port_file.exists() and port_file.read_text().count("\n") >= 1):
            if self.proc.poll() is not None or time.monotonic() - t0 > timeout:
                self.close()
                raise RuntimeError("chromium did not start (no DevToolsActivePort)")
            time.sleep(0.05)
        port = int(port_file.read_text().split()[0])
        page = None
        while page is None:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=timeout) as r:
                page = next((t for t in json.load(r) if t.get("type") == "page"), None)
            if page is None:
                if time.monotonic() - t0 > timeout:
                    raise RuntimeError("chromium has no page target")
                time.sleep(0.05)
        self.ws = _WebSocket(page["webSocketDebuggerUrl"], timeout)
        self.next_id = 0
        self.events: list[dict] = []

    def call(self, method: str, **params):
        self.next_id += 1
        mid = self.next_id
        self.ws.send(json.dumps({"id": mid, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == mid:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            if "method" in msg:
                self.events.append(msg)

    def wait_event(self, name: str, timeout: float | None = None) -> dict:
        t0 = time.monotonic()
        for e in self.events:
            if e["method"] == name:
                return e
        while time.monotonic() - t0 < (timeout or self.timeout):
            msg = json.loads(self.ws.recv())
            if "method" in msg:
                self.events.append(msg)
                if msg["method"] == name:
                    return msg
        raise TimeoutError(name)

    def drain(self, seconds: float) -> None:
        """Collect events for a while (late console errors)."""
        self.ws.sock.settimeout(seconds)
        try:
            while True:
                msg = json.loads(self.ws.recv())
                if "method" in msg:
                    self.events.append(msg)
        except (socket.timeout, TimeoutError):
            pass
        finally:
            self.ws.sock.settimeout(self.timeout)

    def load(self, url: str) -> None:
        self.events.clear()
        self.call("Page.navigate", url=url)
        self.wait_event("Page.loadEventFired")
        self.drain(0.3)

    def eval(self, js: str):
        r = self.call("Runtime.evaluate", expression=js, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"page script failed: {r['exceptionDetails']}")
        return r["result"].get("value")

    def click(self, x: float, y: float) -> None:
        for kind in ("mouseMoved", "mousePressed", "mouseReleased"):
            self.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left",
                      clickCount=0 if kind == "mouseMoved" else 1)

    def errors(self) -> list[str]:
        out = []
        for e in self.events:
            p = e.get("params", {})
            if e["method"] == "Runtime.exceptionThrown":
                d = p.get("exceptionDetails", {})
                out.append(f"exception: {d.get('exception', {}).get('description') or d.get('text')} "
                           f"at {d.get('url', '')}:{d.get('lineNumber')}")
            elif e["method"] == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                out.append("console: " + " ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", [])))
            elif e["method"] == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                out.append(f"log: {p['entry'].get('text')} {p['entry'].get('url', '')}")
        return out

    def close(self) -> None:
        try:
            if getattr(self, "ws", None):
                self.ws.close()
        finally:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
            shutil.rmtree(self.profile, ignore_errors=True)


_IMAGES_JS = """Array.from(document.images).map(i => ({src: i.getAttribute('src'), ok: i.complete && i.naturalWidth > 0,
                                                   w: i.naturalWidth}))"""
_COLUMN_JS = """(() => {{
  const t = document.getElementById('leaderboard');
  const col = Array.from(t.tHead.rows[0].cells).findIndex(th => th.dataset.key === '{key}');
  return {{sort: t.tHead.rows[0].cells[col].getAttribute('aria-sort'),
          values: Array.from(t.tBodies[0].rows).map(r => r.cells[col].getAttribute('data-sort') ?? r.cells[col].textContent.trim())}};
}})()"""
_HEADER_XY_JS = """(() => {{
  const th = document.querySelector('#leaderboard th[data-key="{key}"]');
  th.scrollIntoView({{block: 'center'}});
  const r = th.getBoundingClientRect();
  return [r.left + r.width / 2, r.top + r.height / 2];
}})()"""


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


@pytest.fixture(scope="module")
def browser():
    exe = _chromium()
    if exe is None:
        pytest.skip("chromium is not installed (Debian: apt-get install -y chromium)")
    b = _Browser(exe)
    try:
        for domain in ("Runtime", "Log", "Page"):
            b.call(f"{domain}.enable")
        yield b
    finally:
        b.close()


def _num(v: str) -> float:
    return float(v) if v not in ("", None) else np.nan


def test_index_html_in_headless_chromium(results, browser):
    page = results["root"] / "index.html"
    browser.load(page.as_uri())
    assert browser.errors() == []

    imgs = browser.eval(_IMAGES_JS)
    assert len(imgs) == 8
    assert all(i["ok"] for i in imgs), [i["src"] for i in imgs if not i["ok"]]

    n_rows = len(rp.leaderboard_rows(results["res"]))
    before = browser.eval(_COLUMN_JS.format(key="rmse_3d_m"))
    assert len(before["values"]) == n_rows and before["sort"] is None
    for expect in ("ascending", "descending"):
        browser.click(*browser.eval(_HEADER_XY_JS.format(key="rmse_3d_m")))
        after = browser.eval(_COLUMN_JS.format(key="rmse_3d_m"))
        assert after["sort"] == expect
        v = [_num(x) for x in after["values"]]
        fin = [x for x in v if not np.isnan(x)]
        assert fin == sorted(fin, reverse=expect == "descending")
        assert sorted(after["values"]) == sorted(before["values"])     # same rows, reordered
    browser.click(*browser.eval(_HEADER_XY_JS.format(key="solver")))
    names = browser.eval(_COLUMN_JS.format(key="solver"))["values"]
    assert names == sorted(names, key=str.lower)
    browser.drain(0.2)
    assert browser.errors() == []


def test_browser_check_catches_a_broken_page(tmp_path, browser):
    """The checks above are not vacuous: a missing image and a script error are both seen."""
    bad = tmp_path / "bad.html"
    bad.write_text('<!DOCTYPE html><html><head><link rel="icon" href="data:,"></head><body>'
                   '<img src="missing.png"><script>undefinedFunction();</script></body></html>')
    browser.load(bad.as_uri())
    assert not all(i["ok"] for i in browser.eval(_IMAGES_JS))
    errs = browser.errors()
    assert any("undefinedFunction" in e for e in errs), errs
