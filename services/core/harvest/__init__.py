"""Generated protobuf messages of the Amodal Harvest contract live in `harvest.v1`."""
