"""The recording format every stage builds on: typed blocks, the protobuf schema and codec,
the MCAP writer and reader, recovery of damaged files, and an mcap decoder factory.

docs/recording-format.md documents the format for other tools.
"""
