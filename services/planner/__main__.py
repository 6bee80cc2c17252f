import sys

from services.common.service import run_main
from services.planner.service import PlannerService

sys.exit(run_main(PlannerService))
