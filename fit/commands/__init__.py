"""monodr.fit.commands: the command-line entry points (fit-kitti, eval-kitti, fit-report,
export-mesh, train-heading, train-size); each parses and checks its arguments, then imports the
heavy modules it needs. Nothing in fit imports from here.
"""
