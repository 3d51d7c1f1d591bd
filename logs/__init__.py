"""The flight record: MCAP topics, writer, reader, review, replay."""
