#!/usr/bin/env bash
# Installs what Wall Studio needs on a fresh Debian machine: system libraries, then a project venv.
#   bash scripts/setup.sh            # app only
#   bash scripts/setup.sh --test     # plus test tools (pytest, playwright, Debian chromium)
#   bash scripts/setup.sh --fresh    # rebuild .venv from scratch
set -euo pipefail
cd "$(dirname "$0")/.."

fresh=0; test=0
for arg in "$@"; do
  case "$arg" in
    --fresh) fresh=1 ;;
    --test) test=1 ;;
    *) echo "setup.sh: unknown option '$arg' (valid: --fresh, --test)" >&2; exit 2 ;;
  esac
done

# FFmpeg shared libraries for torchcodec (decoding LeRobot videos); EGL for offscreen MuJoCo.
pkgs=(libavcodec59 libavformat59 libavutil57 libswscale6 libswresample4 libavdevice59 libavfilter8 libegl1)
[ "$test" = 1 ] && pkgs+=(chromium chromium-driver)
missing=()
for p in "${pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing system packages: ${missing[*]}"
  sudo=""; [ "$(id -u)" = 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

py="${PYTHON:-python3.11}"
command -v "$py" >/dev/null || py=python3
[ "$fresh" = 1 ] && rm -rf .venv
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $($py --version)"
  "$py" -m venv .venv
fi
extra=""; [ "$test" = 1 ] && extra="[test]"
echo "setup: installing wall-studio$extra into .venv (first time: a few minutes)"
.venv/bin/python -m pip install -q --disable-pip-version-check -e ".$extra"
