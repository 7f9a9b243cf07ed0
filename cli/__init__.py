"""The armsm command line (click): thin commands over the library."""
