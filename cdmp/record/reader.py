"""Read a recording back: ``{topic: [(log_time [s], message dict), ...]}``."""

from __future__ import annotations

import json
import logging
import os
import struct
from collections.abc import Callable, Iterable
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from cdmp.errors import ConfigError

__all__ = ["read_mcap"]

log = logging.getLogger(__name__)

def read_mcap(
    path: str | os.PathLike,
    *,
    topics: Iterable[str] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, list[tuple[float, dict]]]:
    """Read a recording: ``{topic: [(log_time [s since epoch], message dict), ...]}``.

    Messages of each topic are in log-time order. A file cut short (the recorder was killed)
    is read up to the last complete chunk, with a warning logged.

    Args:
        topics: only these topics (default all).
        progress: called as ``progress(bytes_read, file_size)`` while reading.

    Raises:
        ConfigError: the file does not exist or is not an MCAP file.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"no such recording: {str(path)!r}", value=str(path))
    wanted = set(topics) if topics is not None else None
    size = path.stat().st_size
    channels: dict[int, str] = {}
    out: dict[str, list[tuple[float, dict]]] = {}
    undecodable = 0
    with open(path, "rb") as f:
        reader = StreamReader(f, record_size_limit=1 << 30)
        try:
            for i, record in enumerate(reader.records):
                if progress is not None and i % 2048 == 0:
                    progress(f.tell(), size)
                if isinstance(record, Message):
                    topic = channels.get(record.channel_id)
                    if topic is None or (wanted is not None and topic not in wanted):
                        continue
                    try:
                        body = json.loads(record.data)
                    except ValueError:
                        undecodable += 1
                        continue
                    out.setdefault(topic, []).append((record.log_time * 1e-9, body))
                elif isinstance(record, Channel):
                    channels[record.id] = record.topic
        except (McapError, EOFError, ValueError, OSError, struct.error) as e:
            if not channels and not out:
                raise ConfigError(f"{str(path)!r} is not a readable MCAP file ({e})",
                                  value=str(path)) from None
            log.warning("%s is cut short (%s): read %d topics up to there", path, e, len(out))
    if undecodable:
        log.warning("%s: %d messages were not valid JSON", path, undecodable)
    if progress is not None:
        progress(size, size)
    for rows in out.values():
        rows.sort(key=lambda r: r[0])
    return out

