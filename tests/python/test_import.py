"""The extension module loads into any process: its thread-local storage
fits the static TLS surplus glibc keeps for dlopen()ed libraries."""

import struct
import sys

import pytest

import photoform._photoform as ext

PT_TLS = 7
# glibc's surplus for dlopen()ed initial-exec TLS is about 1.6 KB, shared
# by every such library in the process (OpenCV, torch, ... take some).
TLS_BUDGET = 1024


def tls_size(path):
    """The memory size of the PT_TLS segment of an ELF64 file (0 if none)."""
    with open(path, "rb") as f:
        head = f.read(64)
        assert head[:4] == b"\x7fELF" and head[4] == 2, f"{path}: not an ELF64 file"
        order = "<" if head[5] == 1 else ">"
        phoff = struct.unpack_from(order + "Q", head, 0x20)[0]
        phentsize, phnum = struct.unpack_from(order + "HH", head, 0x36)
        f.seek(phoff)
        table = f.read(phentsize * phnum)
    for i in range(phnum):
        p_type = struct.unpack_from(order + "I", table, i * phentsize)[0]
        if p_type == PT_TLS:
            return struct.unpack_from(order + "Q", table, i * phentsize + 0x28)[0]
    return 0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="ELF and glibc's static TLS are Linux's")
def test_thread_local_storage_fits_the_static_tls_surplus():
    # The solver's per-thread scratch once lived in TLS by value (1.8 KB):
    # importing the module then failed with "cannot allocate memory in
    # static TLS block".
    size = tls_size(ext.__file__)
    assert size <= TLS_BUDGET, f"{ext.__file__}: {size} bytes of TLS (budget {TLS_BUDGET})"
