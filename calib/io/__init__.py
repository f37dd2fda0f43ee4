"""Capture files: readers and writers of every format, and where a file keeps its channels."""
