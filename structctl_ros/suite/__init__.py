"""The suite layer, above core, bag and nodes: evaluation studies and checks across a whole suite."""
