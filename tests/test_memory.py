"""The console scripts' memory setting (:mod:`gen.memory`): numpy's huge pages off unless the
environment says otherwise."""

import os

from gen import memory


def test_configure_memory_turns_numpy_huge_pages_off(monkeypatch):
    monkeypatch.delenv(memory.ENV, raising=False)
    before = memory.set_huge_pages(True)
    try:
        memory.configure_memory()
        assert memory.set_huge_pages(False) is False  # it was off
        assert os.environ[memory.ENV] == "0"  # worker processes start with the same setting
        monkeypatch.setenv(memory.ENV, "1")
        memory.set_huge_pages(True)
        memory.configure_memory()  # an explicit setting rules
        assert memory.set_huge_pages(True) is True
    finally:
        memory.set_huge_pages(before)


def test_keep_freed_memory_where_glibc_and_no_setting_of_its_own(monkeypatch):
    import platform

    for k in memory.MALLOC_ENV:
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("GLIBC_TUNABLES", "glibc.pthread.rseq=0")  # not a malloc setting
    assert memory.keep_freed_memory() is (platform.libc_ver()[0] == "glibc")
    monkeypatch.setenv("GLIBC_TUNABLES", "glibc.malloc.trim_threshold=131072")  # glibc's own setting rules
    assert memory.keep_freed_memory() is False
    monkeypatch.delenv("GLIBC_TUNABLES")
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "131072")
    assert memory.keep_freed_memory() is False
