import sys

from services.common.service import run_main
from services.robot_bridge.service import BridgeService

sys.exit(run_main(BridgeService))
