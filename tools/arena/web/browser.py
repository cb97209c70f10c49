"""A headless Chromium for the tests, the benchmark and the screenshot: Debian's own, driven by Selenium.

Debian's ``chromium`` and ``chromium-driver`` packages (``apt-get install chromium
chromium-driver``); nothing is downloaded: Selenium is given the driver's path, so its own
driver manager never runs.  :func:`unavailable` says why a browser cannot be had here.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

CHROMIUM = os.environ.get("KOBOT_CHROMIUM", "/usr/bin/chromium")
CHROMEDRIVER = os.environ.get("KOBOT_CHROMEDRIVER", "/usr/bin/chromedriver")
FLAGS = (
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-dev-shm-usage",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-extensions",
    "--disable-default-apps",
    "--no-first-run",
    "--no-default-browser-check",
    "--mute-audio",
)


def unavailable() -> str | None:
    """None if a browser can be driven here, else why not (one line naming the fix)."""
    if importlib.util.find_spec("selenium") is None:
        return "selenium is not installed (pip install 'kobot-agent[test]')"
    for path, package in ((CHROMIUM, "chromium"), (CHROMEDRIVER, "chromium-driver")):
        if not (Path(path).is_file() and os.access(path, os.X_OK)):
            return f"{path} is missing (apt-get install {package})"
    return None


class Browser:
    """A headless Chromium window of ``width`` x ``height`` with a fresh profile, closed by ``close``."""

    def __init__(self, width: int = 1400, height: int = 1000, scale: float = 1.0) -> None:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service

        problem = unavailable()
        if problem:
            raise RuntimeError(problem)
        self.profile = tempfile.mkdtemp(prefix="kobot-chromium-")
        options = webdriver.ChromeOptions()
        options.binary_location = CHROMIUM
        for flag in FLAGS:
            options.add_argument(flag)
        options.add_argument(f"--user-data-dir={self.profile}")
        options.add_argument(f"--window-size={width},{height}")
        options.add_argument(f"--force-device-scale-factor={scale}")
        # the console, and every request the page makes (Network.* events: what the server was sent)
        options.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
        try:
            self.driver: Any = webdriver.Chrome(
                service=Service(executable_path=CHROMEDRIVER), options=options
            )
        except Exception:
            shutil.rmtree(self.profile, ignore_errors=True)
            raise
        self.driver.set_page_load_timeout(30)
        self.driver.set_script_timeout(30)

    def close(self) -> None:
        try:
            self.driver.quit()
        finally:
            shutil.rmtree(self.profile, ignore_errors=True)

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
