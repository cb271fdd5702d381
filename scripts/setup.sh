#!/usr/bin/env bash
# Set up everything the book and the tests need, from nothing but Python 3.10+ and npm:
#   - a virtual environment (.venv, or $EKM_VENV) with the CPU build of torch 2.13.0 and
#     ekm_lite[all] at the versions in requirements/constraints-cpu.txt;
#   - the book's offline JavaScript (MathJax 3, require.js, the Jupyter widget manager) from npm
#     into book/_vendor, so the built HTML loads nothing from a CDN.
# Idempotent: a second run only checks stamps and returns.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=${EKM_VENV:-.venv}
PY=${PYTHON:-python3}
stamp_py="$VENV/.ekm_lite-setup"
want_py=$(cat pyproject.toml requirements/constraints-cpu.txt | sha256sum | cut -c1-16)

if [ ! -x "$VENV/bin/python" ]; then
  echo "setup: creating $VENV"
  "$PY" -m venv "$VENV"
fi
if [ "$(cat "$stamp_py" 2>/dev/null)" != "$want_py" ]; then
  echo "setup: installing torch (CPU) and ekm_lite[all] into $VENV"
  "$VENV/bin/python" -m pip install --quiet --upgrade pip
  # torch first and pinned: the CPU wheel. Everything else must then not pull another torch.
  "$VENV/bin/python" -m pip install --quiet "torch==${EKM_TORCH_VERSION:-2.13.0}"
  # PYTHONWARNINGS reaches the build backend: it silences setuptools' editable-install banner
  PYTHONWARNINGS=ignore "$VENV/bin/python" -m pip install --quiet \
    -c requirements/constraints-cpu.txt -e ".[all]"
  "$VENV/bin/python" -m ipykernel install --sys-prefix --name python3 >/dev/null
  echo "$want_py" > "$stamp_py"
fi

# Offline JavaScript for the book (versions pinned here; see INSTALL.md, "Offline notes").
VENDOR=book/_vendor
npm_pkgs="mathjax@3.2.2 requirejs@2.3.8 @jupyter-widgets/html-manager@1.0.15"
stamp_js="$VENDOR/.stamp"
layout_js="trimmed-1"  # bump when the files copied below change
if [ "$(cat "$stamp_js" 2>/dev/null)" != "$npm_pkgs $layout_js" ]; then
  echo "setup: fetching the book's JavaScript from npm ($npm_pkgs)"
  tmp=$(mktemp -d)
  trap 'rm -rf "$tmp"' EXIT
  # shellcheck disable=SC2086
  npm install --silent --no-audit --no-fund --ignore-scripts --prefix "$tmp" $npm_pkgs
  rm -rf "$VENDOR" "$VENDOR.tmp"
  mkdir -p "$VENDOR.tmp"
  # Only what the pages load: MathJax's tex-chtml component with its CHTML fonts, the TeX
  # extensions it autoloads, and the menu's accessibility parts (loaded when a reader turns
  # them on); the widget manager's AMD bundles and the web fonts browsers pick (woff2, woff).
  # Left out: the other MathJax bundles and outputs, source maps, eot / ttf / svg fonts.
  es5="$tmp/node_modules/mathjax/es5"
  mkdir -p "$VENDOR.tmp/mathjax/input/tex" "$VENDOR.tmp/mathjax/output" "$VENDOR.tmp/html-manager"
  cp "$es5/tex-chtml.js" "$tmp/node_modules/mathjax/LICENSE" "$VENDOR.tmp/mathjax/"
  cp -r "$es5/output/chtml" "$VENDOR.tmp/mathjax/output/"
  cp -r "$es5/input/tex/extensions" "$VENDOR.tmp/mathjax/input/tex/"
  cp -r "$es5/a11y" "$es5/sre" "$es5/ui" "$es5/adaptors" "$VENDOR.tmp/mathjax/"
  cp "$tmp/node_modules/requirejs/require.js" "$VENDOR.tmp/require.js"
  dist="$tmp/node_modules/@jupyter-widgets/html-manager/dist"
  cp "$dist"/embed-amd.js "$dist"/libembed-amd.js "$dist"/*.LICENSE.txt "$dist"/*.woff2 \
     "$dist"/*.woff "$VENDOR.tmp/html-manager/"
  echo "$npm_pkgs $layout_js" > "$VENDOR.tmp/.stamp"
  mv "$VENDOR.tmp" "$VENDOR"
fi

# Headless Chromium for the browser test of the built book (tests/browser, run by .ci/run): the
# Debian packages chromium and chromium-driver (the driver matches the browser's version), and a
# font. Installed only where they are missing and apt-get can be run (as root); else a hint.
if [ ! -x /usr/bin/chromium ] || [ ! -x /usr/bin/chromedriver ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "setup: installing chromium and chromium-driver (apt-get) for the browser test"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
      chromium chromium-driver fonts-liberation >/dev/null
  else
    echo "setup: no /usr/bin/chromium and /usr/bin/chromedriver: the browser test of the book" \
         "(tests/browser) will skip. Install them: 'sudo apt-get install chromium" \
         "chromium-driver' (Debian/Ubuntu); macOS: 'brew install --cask chromium chromedriver'," \
         "then set EKM_CHROMIUM and EKM_CHROMEDRIVER."
  fi
fi
