"""A problem file's closed loop: the one runner that every command and study worker calls."""

__all__: list[str] = []
