# Sourced by scripts/test (and scripts/scope_headless): headless Chromium and its WebDriver for the browser test of
# `mrairc-rt scope` (tests/integration/test_scope_browser.py). Debian's `chromium` and `chromium-driver` packages
# (/usr/bin/chromium, /usr/bin/chromedriver) are installed with apt-get when missing and we are root; quietly, and
# never fatal: without them the browser test is skipped (outside CI) or fails (in CI) and says why.
if [ ! -x /usr/bin/chromium ] || [ ! -x /usr/bin/chromedriver ]; then
    if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
        echo "[setup] installing chromium + chromium-driver (apt-get) for the browser test" >&2
        export DEBIAN_FRONTEND=noninteractive
        { apt-get update -qq && apt-get install -y -qq --no-install-recommends chromium chromium-driver \
            fonts-liberation; } >/tmp/mrairc-apt-chromium.log 2>&1 \
            || echo "[setup] apt-get could not install chromium (log: /tmp/mrairc-apt-chromium.log)" >&2
    else
        echo "[setup] /usr/bin/chromium or /usr/bin/chromedriver missing (not root: apt-get install chromium" \
             "chromium-driver); the browser test will say so" >&2
    fi
fi
