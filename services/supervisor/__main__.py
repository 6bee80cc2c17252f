import sys

from services.common.service import run_main
from services.supervisor.service import SupervisorService

sys.exit(run_main(SupervisorService))
