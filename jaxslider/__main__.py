"""`python -m jaxslider VERB ...`: the same command line as the `jaxslider` console script."""
import sys

from .cli import main

sys.exit(main())
