"""The TK object model: names, indices, types, units, ranges, modes, baud and fault tables."""
