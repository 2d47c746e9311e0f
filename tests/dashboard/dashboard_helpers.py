"""Shared parts of the dashboard tests: the dashboard as a real child process, a real browser.

The browser is Debian's chromium driven by its chromedriver (no browser downloads). Where
they are missing the browser tests are skipped with the reason, except under CI (``CI`` set),
where a missing browser is a failure: `.ci/run` installs it.
"""

from __future__ import annotations

import os
import shutil
import socket
import ssl
import subprocess
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from wetwell.dashboard.commands import WETWELL

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def artifact_dir(tmp_path: Path) -> Path:
    """Where screenshots go: $WETWELL_TEST_ARTIFACTS, else the test's own tmp folder."""
    d = Path(os.environ.get("WETWELL_TEST_ARTIFACTS", tmp_path))
    d.mkdir(parents=True, exist_ok=True)
    return d


class Dashboard:
    """``wetwell dashboard ...`` as a child process; waits until it answers HTTP."""

    def __init__(self, args: list[str], url: str, cwd: Path, context: ssl.SSLContext | None = None) -> None:
        self.url = url
        self.proc = subprocess.Popen(
            [*WETWELL, "dashboard", *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
        )
        t_end = time.monotonic() + 60
        while True:
            if self.proc.poll() is not None:
                out = self.proc.stdout.read().decode() if self.proc.stdout else ""
                raise AssertionError(f"dashboard exited with {self.proc.returncode}: {out}")
            try:
                urllib.request.urlopen(url + "login", timeout=2, context=context)
                break
            except urllib.error.HTTPError:
                break
            except (urllib.error.URLError, ConnectionError, TimeoutError):
                if time.monotonic() > t_end:
                    raise AssertionError(f"dashboard at {url} did not answer within 60 s") from None
                time.sleep(0.2)

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def chrome(width: int = 1500, height: int = 1750, page_load: str = "normal"):  # -> selenium WebDriver
    """Headless chromium, or a skip (a failure under CI) naming what is missing."""
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if not shutil.which(p)]
    if missing:
        msg = (
            f"{', '.join(missing)} not installed (apt-get install chromium chromium-driver; .ci/run does it)"
        )
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    opts.page_load_strategy = page_load  # "eager": get() returns at DOMContentLoaded
    for a in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu",
              f"--window-size={width},{height}", "--force-device-scale-factor=1"):  # fmt: skip
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)


def wait_for(pred, timeout_s: float, what: str, poll_s: float = 0.02):  # type: ignore[no-untyped-def]
    t_end = time.monotonic() + timeout_s
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > t_end:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(poll_s)
