"""The bottom layer: state and command types, frame conversions, TOML loading, the Zenoh wire format,
MAVLink signing and the optional-extra check. Imports nothing else from companion."""
