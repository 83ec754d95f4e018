"""monodr.data_tools: dataset readers, procedural cars and offscreen rendering."""
