"""How packs are made: LAMMPS pours (``pour``), geometric sequential deposition (``sequential``), lattices."""
