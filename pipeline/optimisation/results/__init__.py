"""A stored study's results: the optimum table and its formats, the trials as a table (``nes query``), the
lookups of stored studies, the report and its figures.  Reads storage; runs no stage."""
