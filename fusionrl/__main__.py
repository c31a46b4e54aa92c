"""`python -m fusionrl` is the `fusion` command."""

from fusionrl.app.cli import main

main()
