"""bus: what every process shares on the wire: keys, msgspec messages, Zenoh session config."""
