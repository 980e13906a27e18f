#!/usr/bin/env bash
# Install Debian's chromium (for the browser end-to-end test, tests/test_web_e2e.py) and a colour
# emoji font (the UI's contact-phase icons) if they are missing.
# Playwright drives this system browser (executable_path=/usr/bin/chromium); it downloads no browser.
set -euo pipefail
if [ -x /usr/bin/chromium ] && [ -e /usr/share/fonts/truetype/noto/NotoColorEmoji.ttf ]; then
    exit 0
fi
SUDO=""
if [ "$(id -u)" != "0" ]; then
    if command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else
        echo "install_chromium.sh: not root and no sudo; install Debian's chromium by hand" >&2; exit 1
    fi
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq chromium fonts-noto-color-emoji
test -x /usr/bin/chromium
/usr/bin/chromium --version
