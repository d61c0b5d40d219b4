"""The one log format (MCAP + JSON + JSON Schema per channel), its reader/writer and importers."""

from monitor.logs.io import METADATA_NAME, LogError, LogReader, LogWriter, ReadStats, write_log
from monitor.logs.schemas import SCHEMAS, TOPIC_SCHEMA, schema_for_topic

__all__ = [
    "LogError",
    "LogReader",
    "LogWriter",
    "ReadStats",
    "write_log",
    "METADATA_NAME",
    "SCHEMAS",
    "TOPIC_SCHEMA",
    "schema_for_topic",
]
