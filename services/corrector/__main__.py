import sys

from services.common.service import run_main
from services.corrector.service import CorrectorService

sys.exit(run_main(CorrectorService))
