import sys

from services.common.service import run_main
from services.skills.service import SkillsService

sys.exit(run_main(SkillsService))
