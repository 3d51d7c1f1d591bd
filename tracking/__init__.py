"""The tracking method of Siam & ElHelw: frame in, tracks out. No I/O, no clocks, no drawing."""
