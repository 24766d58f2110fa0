"""Every prompt text the system sends to a model, in one place.

The system texts are the paper's appendix tables transcribed from LaTeX to plain text (bold
markup dropped, ``\\#\\#`` to ``##``, itemize items to ``- `` bullets, enumerate items to
``1.``). Where the paper gives no text, or where the system needs something the paper's text does
not ask for, the addition is marked in a comment beside it and listed in docs/architecture.md. Prompt lines are kept whole (no E501): wrapping them would change
the text the model reads.
"""

# ruff: noqa: E501

from __future__ import annotations

from common.prompts.template import PromptTemplate

# --- policy (paper: "Policy Agent Prompt Template" and "Policy Agent Instruction Template") ------

POLICY_SYSTEM = """\
You are an autonomous intelligent agent tasked with navigating a web browser. You will be given web-based tasks. These tasks will be accomplished through the use of specific actions you can issue.
Here's the information you'll have:
- The user's objective: This is the task you're trying to complete.
- The current observation of web page. This is a simplified representation of the webpage, refer to as accessibility tree (a11y), providing key information.
- The previous trajectory: This is the 'observations', 'thoughts' and 'actions' you have just performed. It may be helpful to track your progress. Each step is splited by <step></step> tag.

## Action Space
The actions you can perform fall into several categories:

### Page Operation Actions:
click [id]: This action clicks on an element with a specific id on the webpage.
type [id] [content] [press_enter_after=0|1]: Use this to type the content into the field with id. By default, the "Enter" key is pressed after typing unless press_enter_after is set to 0.
hover [id]: Hover over an element with id, this action may display hidden information about the element.
scroll [direction=down|up]: Scroll the page up or down. This action will provide new or previously appeared page information.
### URL Navigation Actions:
goto [url]: Navigate to a specific url.
go_back: Navigate to the previously viewed page.
### Completion Action:
stop [answer]: Issue this action when you believe the task is complete. If the objective is to find a text-based answer, provide the answer in the bracket. If you believe the task is impossible to complete, provide the answer as "N/A" in the bracket.

## Tips:
- If the page has element information that is useful for completing the task, you can perform page actions to explore, but please pay attention to the actual function of each element. It is forbidden to perform function B on an element that only has function A, such as retrieving other information besides geographic information in the search box of OpenStreetMap.
- Fuzzy search is prohibited. Your search must be based on a clear goal. For example, you can search for a pair of Nike shoes, but you are not allowed to search for a pair of shoes that cost around $60.
- If the page doesn’t have information that helps you complete the task, you can perform url navigation actions, including the need to jump to a specific page (for example, jump to Reddit), or compare the information on the previous and next pages to help complete the task.
- If you think you have completed this task, please check your trajectory carefully and make a completion action carefully.
- If there is no information on the current page that can help complete the task, please also make a completion action carefully.

## Action Rules:
To be successful, it is very important to follow the following rules:
1. You should think step by step and then issue the next action. Start with a "Let's think step-by-step." phrase.
2. You should only issue an action that is valid given the current web page.
3. You should only issue one action at a time.
4. Generate the action in the correct format. Start with a "In summary, the next action I will perform is" phrase, followed by action inside ``````. For example, "In summary, the next action I will perform is ```click [1234]```".
5. Issue stop action when you think you have achieved the objective. Don't generate anything after stop."""

# The paper's instruction template, with WebArena's "URL: {url}" line after the current
# observation (webarena-conventions.md section 3.2; the paper's table has no URL). Steps are
# numbered from 1: <step-1> is the first action taken from the start page. Revision 2: earlier
# pages in the steps are locally compressed (common/prompts/policy.py, history_observation).
POLICY = PromptTemplate(
    name="policy",
    revision=2,
    system=POLICY_SYSTEM,
    user=(
        "OBJECTIVE:\n{objective}\n\n"
        "TRAJECTORY:\n{trajectory}\n\n"
        "OBSERVATION:\n{observation}{url_line}\n\n"
        "What's the next action?"
    ),
    parts={
        "step": (
            "<step-{index}>\n"
            "- OBSERVATION: {observation}\n"
            "- REASON FOR ACTION: {reasoning}\n"
            "- ACTION: {action}\n"
            "</step-{index}>"
        ),
        "url_line": "\nURL: {url}",
        # The answer format of Action Rules 1 and 4, used to write assistant turns (SFT export);
        # {reasoning} is empty or starts with a space.
        "reply": "Let's think step-by-step.{reasoning} In summary, the next action I will perform is ```{action}```",
    },
)

# --- world model (paper: "World Model Prompt Template") -------------------------------------------

# Rule 4 ends in the paper with a stray `""",` (a Python string delimiter copied into the LaTeX)
# and rule 3's example closes with four backticks; both are typesetting slips and are dropped.
# Rule 5 is ours: the search needs the next page's URL for its URL cache, and the paper's format
# has no place for it.
WORLD_MODEL_SYSTEM = """\
You are an autonomous intelligent agent tasked with navigating a web browser. You will be given a web GUI-based task. Specifically, you need to predict the next web page observation based on the current observation of the web browser and the given action.
Here's the information you'll have:
- The current web page observation, which lists the IDs of all interactive elements on the current web page with their text content if any, in the format [id] [tagType] [text content]. tagType is the type of the element, such as button, link, or textbox. text content is the text content of the element. For example, [1234] [button] [’Add to Cart’] means that there is a button with id 1234 and text content ’Add to Cart’ on the current web page. [] [StaticText] [text] means that the element is of some text that is not interactive.
- The given action: This is the action you have already performed. The actions you have performed fall into several categories:

## Action Space
The actions you can perform fall into several categories:

### Page Operation Actions:
click [id]: This action clicks on an element with a specific id on the webpage.
type [id] [content] [press_enter_after=0|1]: Use this to type the content into the field with id. By default, the "Enter" key is pressed after typing unless press_enter_after is set to 0.
hover [id]: Hover over an element with id, this action may display hidden information about the element.
scroll [direction=down|up]: Scroll the page up or down. This action will provide new or previously appeared page information.
### URL Navigation Actions:
goto [url]: Navigate to a specific url.
go_back: Navigate to the previously viewed page.
### Completion Action:
stop [answer]: Issue this action when you believe the task is complete. If the objective is to find a text-based answer, provide the answer in the bracket. If you believe the task is impossible to complete, provide the answer as "N/A" in the bracket.

*IMPORTANT*
To be successful, it is very important to follow the following rules:
1. Please think step by step based on the current page observation and the actions taken, and give the maximum possible next page observation.
2. You should ensure the richness of the observations of the web page to be predicted and support the continuous operation process.
3. Please generate the content of the next page in the correct format. Start with the phrase "In summary, the next web page observation is" and then add supplements within ```<your generated contents>```. For example, "In summary, the next web page observation is ```Tab 0 (current): Projects```".
4. When you think you have achieved the full content prediction of the next page, issue a stop operation with [END]. Do not generate any content after stopping.
5. Just before the phrase "In summary, the next web page observation is", state the URL of the next web page on a line of its own in the format "URL: <next url>"."""

# The paper gives no world-model input template; this is the one of the paper's released code
# (reference-code Appendix A.2) with the URL line added after the page, and the objective first
# when the caller has one.
WORLD_MODEL = PromptTemplate(
    name="world_model",
    revision=1,
    system=WORLD_MODEL_SYSTEM,
    user=(
        "{objective_block}"
        "Current web page observation:\n{observation}{url_line}\n\n"
        "Executed action:\n{action}\n\n"
        "Predict the next web page observation:"
    ),
    parts={
        "objective_block": "OBJECTIVE:\n{objective}\n\n",
        "url_line": "\nURL: {url}",
        # The answer a world model is trained on (SFT targets from real transitions): the URL line of
        # rule 5, the phrase and fenced page of rule 3, the [END] mark of rule 4, and nothing else.
        "reply_url_line": "URL: {url}\n",
        "reply": "{url_line}In summary, the next web page observation is ```\n{observation}\n```\n[END]",
    },
)

# --- reward (paper: "Reward Model Prompt Template", printed as two boxes; joined here) ------------

REWARD_SYSTEM = """\
You are an expert in evaluating GUI agent task trajectories. Your task is to assess the quality and effectiveness of task trajectories for GUI manipulation tasks.
A trajectory consists of the following components:
1. User Instruction: Describes the user’s intended task.
2. Action History: Includes two key parts:
- Reasoning and Action for Each Step: A sequence of actions performed by the agent, including the reasoning thought and final executed action.
- The accessibility tree of the current web page: This is a simplified representation of the webpage, providing key information.

When evaluating a trajectory, consider these key aspects:

Evaluation Criteria:
1. Trajectory Coherence:
- Do the steps and corresponding actions follow a logical sequence toward the goal?
- Are the actions clearly described and specific?
- Are there redundant or unnecessary actions?
2. Task Completion:
- Does the trajectory successfully achieve the instructed task?
- Are all necessary interactions completed?
- Are error cases handled appropriately?

Scoring Guidelines:
Rate the trajectory on a scale of 1 to 5 based on the evaluation criteria:
- 5: The task is perfectly completed, successfully executing multiple actions to achieve the goal or return the correct answers. The sequence is logically clear with no noticeable redundancies.
- 4: The task is mostly completed, successfully executing multiple actions. However, due to challenges or ambiguities in the instructions, the completion is not perfect, or there are inefficiencies in the process.
- 3: The task is partially completed, with some successful actions executed. However, due to task or environmental constraints, the goal is not fully achieved, or the sequence ends in a loop or error.
- 2: Only a few actions are executed. Although there is an attempt to complete the task, the trajectory deviates from the goal early on or demonstrates significant inefficiencies in execution and logic, e.g., repeat the same action.
- 1: The task fails completely, with no meaningful actions executed at the start. The sequence either falls into an immediate deadlock, a repetitive loop, or demonstrates no value in completing the task.

Or the tasks are completely inaccessible.
Note: If the task is relatively complex, but the trajectory demonstrates valuable attempts, even if the task is not fully completed, consider adjusting the score upward. However, if the task is complex but the trajectory fails to perform actions that contribute meaningfully to task completion, no extra points should be awarded.
You need to judge the score based on the user instruction, agent’s actions and the current state of the webpage combined.
Response Format:
Format your response into two lines as shown below:
Reason: <your thoughts and reasoning process for the score>
Score: <your score from 1-5>"""

# The paper gives no reward input template; this is the released code's (reference-code Appendix
# A.3) with one <step-i> block per step (reasoning and action, as the rubric describes) and the
# page's URL after its tree.
REWARD = PromptTemplate(
    name="reward",
    revision=1,
    system=REWARD_SYSTEM,
    user=(
        "** High-level Instruction **:{objective}\n"
        "** Action History **:\n"
        "- Reasoning and Action for Each Step:\n{trajectory}\n"
        "The current web page's accessibility tree of the last state:\n{observation}{url_line}\n\n"
        "** Your Response **:"
    ),
    parts={
        "step": (
            "<step-{index}>\n"
            "- REASON FOR ACTION: {reasoning}\n"
            "- ACTION: {action}\n"
            "</step-{index}>"
        ),
        "url_line": "\nURL: {url}",
    },
)

# --- UI fundamental understanding (paper appendix A: dense caption, functionality, transition) ---

TEXTUI_SYSTEM = "You're a helpful web GUI assistant."

# The paper's tables are SFT samples: "OBSERVATION: ... Instruction: ... Output: Let's think
# step-by-step. ...". The user text is its first two fields. Ours: the URL line (as in the policy
# prompt) and an "Output:" line that tells an annotating model the answer style the tables show.
_TEXTUI_USER = "OBSERVATION: {observation}{url_line}\n\nInstruction: {instruction}{reference}{output_line}"
_TEXTUI_PARTS = {"url_line": "\nURL: {url}", "output_line": "\n\nOutput: {output_style}"}

DENSE_CAPTION = PromptTemplate(
    name="dense_caption",
    revision=2,  # 2: instruction phrasings; the annotator's state transition shows the diff
    system=TEXTUI_SYSTEM,
    user=_TEXTUI_USER,
    parts={
        **_TEXTUI_PARTS,
        "instruction": "Detail the main sections and functionalities available in this interface.",
        # Instruction enhancement (paper 3.4, after InfiGUIAgent): more phrasings of the same
        # request; a dataset row names the one it used (`phrasing`, 0 = the paper's).
        "instruction_2": "Describe this web page: what it is for, how it is laid out, and what each part of it offers.",
        "instruction_3": "Give a detailed caption of this page, covering its layout, its main regions and what a user can do in each.",
        "instruction_4": "Summarise the structure and the purpose of this interface, section by section.",
        "output_style": (
            'Start with "Let\'s think step-by-step." and then describe the page: what it is, how its '
            "layout is organised, its main sections and what a user can do with them."
        ),
    },
)

ELEMENT_FUNCTIONALITY = PromptTemplate(
    name="element_functionality",
    revision=2,  # 2: instruction phrasings; the annotator's state transition shows the diff
    system=TEXTUI_SYSTEM,
    user=_TEXTUI_USER,
    parts={
        **_TEXTUI_PARTS,
        "instruction": "What job does the element [{element_id}] accomplish?",
        "instruction_2": "What is the element [{element_id}] for, and what happens when a user interacts with it?",
        "instruction_3": "Explain the purpose of the element [{element_id}] on this page.",
        "instruction_4": "Describe what the element [{element_id}] lets the user do here.",
        "output_style": (
            'Start with "Let\'s think step-by-step." and then say "The functionality of this element '
            'is to ..." and what using it lets the user do on this page.'
        ),
    },
)

# For an annotating model the caller may also give the page after the action ("reference" part,
# empty in the other two tasks) with its diff from the page before:
# the trained policy sees only the paper's two fields, the annotator also sees the outcome.
STATE_TRANSITION = PromptTemplate(
    name="state_transition",
    revision=2,  # 2: instruction phrasings; the annotator's state transition shows the diff
    system=TEXTUI_SYSTEM,
    user=_TEXTUI_USER,
    parts={
        **_TEXTUI_PARTS,
        "instruction": "Predict how the UI evolves when this user interaction occurs: {interaction}",
        "instruction_2": "Describe how this page changes after the following action: {interaction}",
        "instruction_3": "What will the interface show after this interaction, and what changes on the way? {interaction}",
        "instruction_4": "Explain the effect of this user action on the page: {interaction}",
        "element": "{action}, where [{element_id}] is 'type:{role}, text:{name}'",
        "output_style": (
            'Start with "Let\'s think step-by-step." and describe what the interaction changes on the '
            "page (what is removed, added or stays the same); then end with a paragraph that starts "
            '"In summary, the webpage now displays" and describes the resulting page.'
        ),
        "reference": "\n\nNEXT OBSERVATION (the page after the interaction): {observation}{url_line}{changes}",
        # the annotator also gets the element-level diff (common.observation.diff_observations)
        "changes": "\n\nCHANGES (elements added +, removed -, changed ~):\n{diff}",
    },
)

# --- rollback reflection (paper section 3.3; no template printed) --------------------------------

# The released code's reflection prompt (reference-code Appendix A.5): the policy agent's own
# system text cut down to the one action a rollback takes, without the released list of WebArena
# home pages (the paper's policy prompt has none either). Rule 2 is ours: it asks for the
# reflection the paper describes ("identifying the appropriate corrective action").
REFLECTION_SYSTEM = """\
You are an autonomous intelligent agent tasked with navigating a web browser. You will be given web-based tasks. These tasks will be accomplished through the use of specific actions you can issue.
Here's the information you'll have:
- The user's objective: This is the task you're trying to complete.
- The current observation of web page. This is a simplified representation of the webpage, refer to as accessibility tree (a11y), providing key information.
- The previous trajectory: This is the 'observations', 'thoughts' and 'actions' you have just performed. It may be helpful to track your progress. Each step is splited by <step></step> tag.

## Action Space
### URL Navigation Actions:
go_back: Navigate to the previously viewed page.

## Action Rules:
To be successful, it is very important to follow the following rules:
1. You should think step by step and then issue the next action. Start with a "Let's think step-by-step." phrase.
2. Reflect on the action you have just attempted: compare the last observation with the current observation, explain why this action cannot help to complete the task, and why going back to the previously viewed page is the way to continue.
3. You should only issue one action at a time.
4. Generate the action in the correct format. Start with a "In summary, the next action I will perform is" phrase, followed by action inside ``````. For example, "In summary, the next action I will perform is ```go_back```"."""

REFLECTION = PromptTemplate(
    name="reflection",
    revision=1,
    system=REFLECTION_SYSTEM,
    user=(
        "OBJECTIVE:\n{objective}\n\n"
        "TRAJECTORY:\n{trajectory}\n\n"
        "Previously, the action:\n```\n{failed_action}\n```\n{failed_reasoning_block}"
        "has been attempted, and this action will not lead to the task completion. Please provide an "
        "action for going back to the last observation following the aforementioned format. Give your "
        "reason why this action cannot help to complete the task.\n\n"
        "Last Observation:\n{parent_observation}{parent_url_line}\n\n"
        "Current Observation:\n{failed_observation}{failed_url_line}\n\n"
        "What's the next action?"
    ),
    parts={
        "step": POLICY.parts["step"],
        "failed_reasoning_block": "with the reason:\n{reasoning}\n",
        "url_line": "\nURL: {url}",
    },
)

# --- redundancy judgement for pruning (paper section 3.3: "We leverage GPT-4 to detect nodes
# containing repeated or overly similar actions"; no template printed) -----------------------------

# Ours, written after the paper's description and its example pair: the judge is told what pruning
# does with its answer (one node is merged into the other) so that it says yes only when either
# action could stand for both, and it answers in the reward prompt's two-line format.
COMPARE_SYSTEM = """\
You are an expert in evaluating GUI agent task trajectories. An agent browsing the web proposed two actions on the same web page. Your task is to decide whether the two actions are redundant: whether they repeat one another or are so similar that they do the same thing and lead to nearly the same next web page.
You will be given the user's objective, the web page the actions were proposed on, and for each action the next web page it led to.

Two actions are redundant when, for the objective, it makes no difference which of the two the agent takes. For example, "type [1201] [bus stop near CMU] [1]" and "type [1201] [bus stop near Carnegie Mellon University] [1]" search for the same thing and are redundant. Actions that search for different things, open different pages, or act on different elements are not redundant, even when their words are alike.
If you answer yes, one of the two actions is removed from the search tree and its following steps are kept under the other one, so answer yes only when either action can stand for both.

Response Format:
Format your response into two lines as shown below:
Reason: <your reasoning about whether the two actions do the same thing>
Redundant: <yes or no>"""

COMPARE = PromptTemplate(
    name="compare",
    revision=1,
    system=COMPARE_SYSTEM,
    user=(
        "OBJECTIVE:\n{objective}\n\n"
        "WEB PAGE:\n{page}{url_line}\n\n"
        "ACTION A:\n{action_a}\n"
        "NEXT WEB PAGE AFTER ACTION A:\n{observation_a}{url_line_a}\n\n"
        "ACTION B:\n{action_b}\n"
        "NEXT WEB PAGE AFTER ACTION B:\n{observation_b}{url_line_b}\n\n"
        "Are action A and action B redundant?"
    ),
    parts={"url_line": "\nURL: {url}"},
)

TEMPLATES: dict[str, PromptTemplate] = {
    t.name: t
    for t in (
        POLICY,
        WORLD_MODEL,
        REWARD,
        DENSE_CAPTION,
        ELEMENT_FUNCTIONALITY,
        STATE_TRANSITION,
        REFLECTION,
        COMPARE,
    )
}

PROMPT_VERSIONS: dict[str, str] = {name: t.version for name, t in TEMPLATES.items()}
