#!/usr/bin/env bash
# Install Debian's libllvm19 for Mitsuba's llvm_ad_rgb variant, where we can.
# Never fatal: without it data_gen probes the variant and falls back to scalar_rgb.
set -u
if ldconfig -p 2>/dev/null | grep -q 'libLLVM.so.19\|libLLVM-19'; then
    exit 0
fi
if [ "$(id -u)" != "0" ] || ! command -v apt-get >/dev/null 2>&1; then
    echo "ssfx: not root or no apt-get: skipping libllvm19 (Mitsuba will use scalar_rgb)"
    exit 0
fi
echo "ssfx: installing Debian's libllvm19 for Mitsuba's llvm_ad_rgb variant"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq >/dev/null 2>&1 || true
apt-get install -y -qq libllvm19 >/dev/null 2>&1 \
    || echo "ssfx: libllvm19 could not be installed (Mitsuba will use scalar_rgb)"
