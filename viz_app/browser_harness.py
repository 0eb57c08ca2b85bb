"""Debian's headless Chromium as the browser benchmarks and browser tests launch it (Playwright
with `executable_path=CHROMIUM`, never a downloaded browser).

The flags keep a root, sandbox-less, GPU-less Chromium from reaching out to the network (this
machine's closed network refuses those connections) and from prompting on first run."""

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
