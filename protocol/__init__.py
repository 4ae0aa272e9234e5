"""Everything that crosses a process boundary: keys, messages, scenario schema, parameters, zenoh setup."""
