<?xml version="1.0" encoding="UTF-8"?>
<!--
  PaperBot paper-airplane task: fold, throw and measure one design per trial until the planned
  number of trials is complete. BehaviorTree.CPP 4 format: opens in Groot2 and loads in BT.CPP;
  `paperbot tree check trees/airplane.xml` validates it against the cell's skills.

  Recovery, from the inside out:
    - a fault while the cell is made ready at the start (an arm error while homing or clearing)
      homes and clears again                   (prepare_cell_retry)
    - a misfeed loads another sheet            (load_paper_retry)
    - a lost holder is attached again          (attach_holder_retry)
    - a camera miss measures again             (measure_retry)
    - anything else that fails in a build (slipped fold, arm error, timeout) discards the sheet,
      homes the arms, and the build starts over with the same design   (build_attempts);
      an arm error during that recovery homes and discards again       (home_and_discard_retry)
    - when the build attempts are exhausted the trial is recorded failed and the run goes on;
      too many failed trials in a row stop the run (record_failed_trial fails).
  After a trial is recorded, think_ahead starts the optimizer on the next design while the cell
  clears the runway and parks its arms (a failure there is not the trial's: ForceSuccess).
  Timeouts (msec) are on the cell's clock: simulated seconds on the simulated cell.
-->
<root BTCPP_format="4" main_tree_to_execute="Airplane">
  <BehaviorTree ID="Airplane">
    <Sequence name="airplane_run">
      <RetryUntilSuccessful name="prepare_cell_retry" num_attempts="3">
        <Timeout name="prepare_cell_timeout" msec="120000">
          <Sequence name="prepare_cell">
            <HomeArms name="home_arms_at_start"/>
            <DiscardSheet name="clear_table_at_start"/>
            <ClearRunway name="clear_runway_at_start"/>
          </Sequence>
        </Timeout>
      </RetryUntilSuccessful>
      <Fallback name="run_all_trials">
        <KeepRunningUntilFailure name="trial_loop">
          <Sequence name="one_trial">
            <TrialsRemaining name="trials_remaining"/>
            <Fallback name="trial_or_record_failure">
              <Sequence name="trial_steps">
                <ProposeDesign name="propose_design" design="{design}" trial="{trial}"/>
                <RetryUntilSuccessful name="build_attempts" num_attempts="3">
                  <Fallback name="build_or_recover">
                    <SubTree ID="BuildThrowMeasure" name="build" design="{design}" trial="{trial}"/>
                    <SubTree ID="RecoverCell" name="recover"/>
                  </Fallback>
                </RetryUntilSuccessful>
                <RecordTrial name="record_trial" trial="{trial}"/>
                <AskNextDesign name="think_ahead"/>
                <ForceSuccess name="reset_cell_for_next_trial">
                  <Sequence name="reset_cell">
                    <Timeout name="clear_runway_after_timeout" msec="10000">
                      <ClearRunway name="clear_runway_after"/>
                    </Timeout>
                    <Timeout name="park_arms_after_timeout" msec="60000">
                      <HomeArms name="park_arms_after"/>
                    </Timeout>
                  </Sequence>
                </ForceSuccess>
              </Sequence>
              <RecordFailedTrial name="record_failed_trial" trial="{trial}"/>
            </Fallback>
          </Sequence>
        </KeepRunningUntilFailure>
        <AllTrialsDone name="all_trials_done"/>
      </Fallback>
      <Timeout name="park_arms_timeout" msec="60000">
        <HomeArms name="park_arms_at_end"/>
      </Timeout>
    </Sequence>
  </BehaviorTree>

  <BehaviorTree ID="BuildThrowMeasure">
    <Sequence name="build_throw_measure">
      <BeginAttempt name="begin_attempt" trial="{trial}"/>
      <RetryUntilSuccessful name="load_paper_retry" num_attempts="3">
        <Timeout name="load_paper_timeout" msec="30000">
          <LoadPaper name="load_paper"/>
        </Timeout>
      </RetryUntilSuccessful>
      <Timeout name="fold_left_timeout" msec="60000">
        <Fold name="fold_left_wing" side="left" design="{design}"/>
      </Timeout>
      <Timeout name="press_left_timeout" msec="30000">
        <PressCrease name="press_left_crease" side="left" design="{design}"/>
      </Timeout>
      <Timeout name="fold_right_timeout" msec="60000">
        <Fold name="fold_right_wing" side="right" design="{design}"/>
      </Timeout>
      <Timeout name="press_right_timeout" msec="30000">
        <PressCrease name="press_right_crease" side="right" design="{design}"/>
      </Timeout>
      <RetryUntilSuccessful name="attach_holder_retry" num_attempts="3">
        <Timeout name="attach_holder_timeout" msec="45000">
          <AttachHolder name="attach_holder"/>
        </Timeout>
      </RetryUntilSuccessful>
      <Timeout name="throw_timeout" msec="30000">
        <Throw name="throw_plane" design="{design}"/>
      </Timeout>
      <RetryUntilSuccessful name="measure_retry" num_attempts="3">
        <Timeout name="measure_timeout" msec="20000">
          <MeasureLanding name="measure_landing" trial="{trial}"/>
        </Timeout>
      </RetryUntilSuccessful>
    </Sequence>
  </BehaviorTree>

  <BehaviorTree ID="RecoverCell">
    <Sequence name="recover_cell">
      <RetryUntilSuccessful name="home_and_discard_retry" num_attempts="3">
        <Sequence name="home_and_discard">
          <Timeout name="home_arms_timeout" msec="60000">
            <HomeArms name="home_arms"/>
          </Timeout>
          <Timeout name="discard_sheet_timeout" msec="60000">
            <DiscardSheet name="discard_sheet"/>
          </Timeout>
        </Sequence>
      </RetryUntilSuccessful>
      <Timeout name="clear_runway_timeout" msec="10000">
        <ClearRunway name="clear_runway"/>
      </Timeout>
      <AlwaysFailure name="rebuild_from_scratch"/>
    </Sequence>
  </BehaviorTree>

  <TreeNodesModel>
    <Condition ID="AllTrialsDone"/>
    <Action ID="AskNextDesign"/>
    <Action ID="AttachHolder"/>
    <Action ID="BeginAttempt">
      <input_port name="trial" type="int">trial number</input_port>
    </Action>
    <Action ID="ClearRunway"/>
    <Action ID="DiscardSheet"/>
    <Action ID="Fold">
      <input_port name="side" type="std::string">which wing: left or right</input_port>
      <input_port name="design" type="dict">the trial's design, {parameter: value}</input_port>
    </Action>
    <Action ID="HomeArms"/>
    <Action ID="LoadPaper"/>
    <Action ID="MeasureLanding">
      <input_port name="trial" type="int">trial number</input_port>
      <output_port name="distance_m" type="double">distance flown along the runway</output_port>
    </Action>
    <Action ID="PressCrease">
      <input_port name="side" type="std::string">which wing: left or right</input_port>
      <input_port name="design" type="dict">the trial's design, {parameter: value}</input_port>
    </Action>
    <Action ID="ProposeDesign">
      <output_port name="design" type="dict">the design to build, {parameter: value}</output_port>
      <output_port name="trial" type="int">its trial number</output_port>
    </Action>
    <Action ID="RecordFailedTrial">
      <input_port name="trial" type="int">trial number</input_port>
    </Action>
    <Action ID="RecordTrial">
      <input_port name="trial" type="int">trial number</input_port>
      <output_port name="reward" type="double">the reward told</output_port>
    </Action>
    <Action ID="Throw">
      <input_port name="design" type="dict">the trial's design, {parameter: value}</input_port>
      <output_port name="release_deg" type="double">release angle used</output_port>
    </Action>
    <Condition ID="TrialsRemaining"/>
  </TreeNodesModel>

</root>
