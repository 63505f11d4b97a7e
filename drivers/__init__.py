"""The hardware-abstraction layer: interfaces, backends and the edge-search kernel."""
