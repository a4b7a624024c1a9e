#!/usr/bin/env bash
# Shared set-up for the README's commands: make sure a Vulkan driver is present for the
# GPU backend (Mesa's lavapipe, a software driver, is enough), installing Debian's
# mesa-vulkan-drivers when it is missing and we can. Never fatal: without a driver the
# CPU backend is used and GPU tests explain how to install one.
# Source it: `. scripts/setup.sh`.

export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}" # quiets Mesa's warnings

lumifit_have_vulkan_driver() {
    # Written for callers under `set -o pipefail`: an unmatched glob or a reader that
    # stops early must not count as a missing driver.
    local icd
    for icd in /usr/share/vulkan/icd.d/*.json /etc/vulkan/icd.d/*.json; do
        if [ -e "$icd" ]; then
            ldconfig -p 2>/dev/null | grep 'libvulkan\.so\.1' >/dev/null
            return
        fi
    done
    return 1
}

if ! lumifit_have_vulkan_driver; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "setup: no Vulkan driver found; installing mesa-vulkan-drivers (lavapipe)..." >&2
        log=/tmp/lumifit-setup-apt.log
        if { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q mesa-vulkan-drivers libvulkan1; } >"$log" 2>&1; then
            echo "setup: installed mesa-vulkan-drivers" >&2
        else
            echo "setup: could not install mesa-vulkan-drivers (see $log); the GPU backend is unavailable and lumifit falls back to the CPU" >&2
        fi
    else
        echo "setup: no Vulkan driver found and no root/apt-get to install one: run 'apt-get install mesa-vulkan-drivers' as root for the GPU backend; lumifit falls back to the CPU" >&2
    fi
fi
