#!/bin/sh
# Makes sure cmocka (Debian: libcmocka-dev) is there: installs it when run as
# root with apt-get, otherwise says exactly what to install and fails.
if pkg-config --exists cmocka 2>/dev/null || [ -f /usr/include/cmocka.h ]; then exit 0; fi
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "cmocka is missing: installing libcmocka-dev with apt-get"
    { apt-get install -y -q libcmocka-dev || { apt-get update -q && apt-get install -y -q libcmocka-dev; }; } >/dev/null 2>&1
    if pkg-config --exists cmocka 2>/dev/null || [ -f /usr/include/cmocka.h ]; then exit 0; fi
    echo "error: apt-get could not install libcmocka-dev" >&2
    exit 1
fi
echo "error: the tests need cmocka: install the Debian package libcmocka-dev (apt-get install libcmocka-dev)" >&2
exit 1
