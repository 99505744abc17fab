#!/usr/bin/env bash
# System packages the test suite needs (Debian): headless Chromium for the report test, and its
# SwiftShader Vulkan driver for the test of the recording in rerun's native viewer.
# Installed here, by the test set-up, never by hand.
set -euo pipefail
if ! command -v chromium >/dev/null 2>&1; then
  if [ "$(id -u)" = "0" ]; then SUDO=""; else SUDO="sudo"; fi
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq >/dev/null
  $SUDO apt-get install -y -qq chromium >/dev/null
fi
# The viewer test runs rerun's native viewer on the SwiftShader Vulkan driver of that package.
if ! grep -q vk_swiftshader_icd.json <(dpkg -L chromium chromium-common 2>/dev/null); then
  if [ "$(id -u)" = "0" ]; then SUDO=""; else SUDO="sudo"; fi
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq >/dev/null
  $SUDO apt-get install -y -qq chromium chromium-common >/dev/null
fi
